"""Views of live and recorded sessions: `glh monitor` (terminal) today, Rerun replay and live views next.

    glh monitor --rig demo
"""
