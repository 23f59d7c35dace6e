"""Content, not code paths: the presets, the paper's scripts and its reproduction, a plug-in.

Every script here is a ``main()`` under a ``__main__`` guard: importing one
runs nothing.  Run one with ``python -m telerecon.scenarios.paper_fig8``.
"""
