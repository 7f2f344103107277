"""arjax: Action Robust Reinforcement Learning (Tessler, Efroni, Mannor, ICML 2019) in JAX/Brax."""

__version__ = "0.1.0"
