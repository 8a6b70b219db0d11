"""The real TORCS 1.3.7 as an SCR server for the kit (``make torcs``; see README.md here).

Start with :mod:`environment.torcs.launcher`.
"""
