"""What runs next to hardware: the glove publisher (`edge.glove`), the hand-controller (`edge.hand`),
the MuJoCo world (`edge.sim`).

    glh glove --source synthetic --rig demo
"""
