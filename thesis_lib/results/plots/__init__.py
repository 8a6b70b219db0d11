"""Plotting functions for every thesis figure; notebooks call them, tests check them.

Submodules: ``evolution`` (Figures 7.2-7.4), ``ceiling`` (notebook 01's bound on the
Section 7.2 fitness), ``architecture`` (Figure 7.1),
``rcnfq`` (Figures 8.1-8.7). The simulated worlds' figures (5.1, 5.2, 6.1, 6.2)
live beside the worlds in ``environment``.
"""
