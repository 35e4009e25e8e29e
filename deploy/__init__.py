"""The `glh` command, the embedded router, the `glh up` supervisor, multi-host role files (deploy/roles/)
and the benchmarks.

    glh --help
"""
