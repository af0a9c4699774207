"""Scoring flow: metrics against ground truth (EPE, AE, nPE) and from events alone (IWE, FWL,
RFWL), and the per-window reports behind `evaedge eval`."""
