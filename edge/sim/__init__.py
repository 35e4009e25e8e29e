"""The MuJoCo test bench: simulated hands, glove and objects, the scripted demonstrator and `glh sim`
(edge/sim/README.md)."""
