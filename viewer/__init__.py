"""Views of live and recorded sessions: `glh monitor` (terminal) and `glh view` (Rerun: replay, live, web).

    glh monitor --rig demo
    glh view recordings/ --web
"""
