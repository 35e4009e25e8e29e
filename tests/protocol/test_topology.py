import numpy as np

from protocol import topology as t


def test_25_nodes_in_spec_order():
    assert t.NUM_NODES == 25
    assert t.NODE_NAMES[:3] == ("Thumb3", "Thumb2", "Thumb1")
    assert t.NODE_NAMES[-6:] == ("Palm1", "Palm2", "Palm3", "Palm4", "InHandThumb", "Hand")
    assert len(set(t.NODE_NAMES)) == 25


def test_finger_nodes_connect_only_along_the_finger():
    a = t.adjacency()
    for finger, nodes in t.FINGERS.items():
        if finger == "palm":
            continue
        for k, node in enumerate(nodes):
            neighbours = {t.NODE_NAMES[j] for j in np.flatnonzero(a[t.NODE_INDEX[node]])}
            along = {nodes[k - 1]} if k > 0 else set()
            along |= {nodes[k + 1]} if k + 1 < len(nodes) else set()
            if node in t.PROXIMAL_NODES:
                along |= set(t.PALM_NODES)
            assert neighbours == along, node


def test_palm_is_fully_connected_and_graph_is_connected():
    a = t.adjacency()
    idx = [t.NODE_INDEX[n] for n in t.PALM_NODES]
    sub = a[np.ix_(idx, idx)]
    assert (sub + np.eye(len(idx)) == 1).all()
    assert np.array_equal(a, a.T) and not a.diagonal().any()
    reach = np.linalg.matrix_power(a + np.eye(25), 25) > 0
    assert reach.all()


def test_kinematics_binding():
    assert t.BVH_JOINT["Index3"] == "HandIndex3"
    assert t.BVH_JOINT["InHandPinky"] == "InHandPinky"
    for n in ("Palm1", "Palm2", "Palm3", "Palm4", "InHandThumb", "Hand"):
        assert t.BVH_JOINT[n] == "Hand"  # the carpometacarpal kinematics
    assert len(t.HAND_JOINTS) == 20
    assert sorted(set(t.NODE_JOINT_INDEX.tolist())) == list(range(20))  # every sensed joint feeds a node
    assert len(t.JOINT_BOUND_NODES) == 20


def test_pad_positions_mirror_for_left():
    right, left = t.pad_position_m("right"), t.pad_position_m("left")
    assert right.shape == (25, 3)
    assert np.allclose(right[:, 0], -left[:, 0]) and np.allclose(right[:, 1:], left[:, 1:])
    assert right[t.NODE_INDEX["Thumb3"], 0] > 0 > right[t.NODE_INDEX["Pinky3"], 0]
