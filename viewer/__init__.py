"""Views of live and recorded sessions: `glh monitor` (terminal) and `glh view` (Rerun replay and live views).

    glh monitor --rig demo
"""
