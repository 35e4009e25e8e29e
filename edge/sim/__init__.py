"""The MuJoCo test bench: simulated hand, glove and objects (not built yet; see issue 4)."""
