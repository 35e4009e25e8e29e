"""The `glh` command, the embedded router, the `glh up` supervisor, and (later) per-role deploy files.

    glh --help
"""
