"""Dataset conversion and preparation: raw tracks -> padded context tensors."""
