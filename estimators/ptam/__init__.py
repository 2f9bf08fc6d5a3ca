"""PTAM-style monocular SLAM estimator (Klein and Murray 2007, as adapted by Weiss et al. 2011)."""
