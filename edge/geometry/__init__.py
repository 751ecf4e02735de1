"""Pothole geometry as pure functions over numpy arrays (SI units, metres).

* :mod:`edge.geometry.profile` - the 3D-profile method of Pan et al. (PCA alignment, height grid,
  RANSAC road plane, region growing, volume = S * sum(d_k)).
* :mod:`edge.geometry.fusion_measure` - the LiDAR-camera fusion measurements of Talha et al.
  (projection, points in a box, k-means on elevation, convex-hull area and volume).
* :mod:`edge.geometry.cloud_io` - the only module here that touches files (PLY, PCD, .npy).
"""
