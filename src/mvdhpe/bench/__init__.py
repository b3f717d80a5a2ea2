"""Benchmarks that print figures and tables (not unit tests), one module per family.

- :mod:`.association`: cross-view matching and tracking scores (simulated, Shelf);
- :mod:`.calibration`: camera errors of the paper's Table 1 methods (simulated, Shelf);
- :mod:`.reconstruction`: PCP and MPJPE with estimated and true cameras (simulated, Shelf);
- :mod:`.tables`: the paper's Tables 2 and 3 on simulated recordings;
- :mod:`.sweep`: the calibration sweep (right, and knowing when it is not);
- :mod:`.detection`: detector speed and the whole chain on the CMU Panoptic photographs;
- :mod:`.common`: sessions, Shelf's true identities and similarity alignment they share;
- :mod:`.commands`: the ``mvdhpe bench ...`` command line (parses and calls).
"""
