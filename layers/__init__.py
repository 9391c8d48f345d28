"""layers: the paper's template models as fixed-weight PyTorch modules (pure torch)."""
