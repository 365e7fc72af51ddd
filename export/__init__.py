"""Export and the numpy-only robot runtime."""
