"""The wearable edge process: glove sources -> fused 25-node samples -> Zenoh.

    glh glove --source synthetic --rig demo --duration 30

source.py (the GloveSource ABC and registry), synthetic.py, hardware.py (bvh.py +
mocap.py for the Noitom broadcast, tactile.py + calibration.py for the pad
array, fusion.py), skeleton.py (demonstrator bone lengths), publisher.py
(`glh glove`), calibrate.py (`glh calibrate tactile`), tactile_sim.py (a
simulated tactile board for demos and tests).
"""
