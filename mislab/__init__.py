"""mislab: a PyTorch (CPU) lab for multiple importance sampling (Kondapaneni et al. 2019)."""

__version__ = "0.1.0"
