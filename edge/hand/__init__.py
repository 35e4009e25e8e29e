"""The hand-controller: force-position hybrid mapping, hand profiles, drivers, safety (edge/hand/README.md).

    glh hand profiles && glh hand --rig demo --profile inspire-right --driver inspire --port sim://inspire --simulated

profile.py (TOML profiles, profiles/*.toml) · mapping.py (c = Γθ(θ̂-θ) + Γh(ĥ-h)) · driver.py (HandDriver
ABC + DRIVERS table) · inspire.py / ruiyan.py / ti5.py / ideal.py (drivers) · *_sim.py (simulated devices) ·
controller.py (inbox, policies, safety, control loop) · service.py (Zenoh run) · cli.py (`glh hand`).
"""
