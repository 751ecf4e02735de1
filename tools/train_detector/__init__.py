"""Training of the shipped pothole detector (PyTorch on CPU; a training-time extra, never on the vehicle)."""
