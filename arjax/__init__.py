"""arjax: Action Robust Reinforcement Learning (Tessler, Efroni, Mannor, ICML 2019) in JAX/Brax.

``import arjax`` gives the Python API (arjax/api.py): ``Config``, ``PRESETS``, ``train``, ``load_run``,
``load_policy``, ``evaluate``. They load lazily, so importing arjax (or a command line that imports
arjax.config) imports no JAX: bad input is refused before JAX starts. ``arjax.train`` and
``arjax.evaluate`` are the modules of those names, made callable as the API's functions.
"""

__version__ = "0.1.0"

_API = {"Config": "arjax.config", "PRESETS": "arjax.config", "ConfigError": "arjax.config",
        "load_run": "arjax.api", "load_policy": "arjax.api", "Run": "arjax.api", "Policy": "arjax.api"}
_CALLABLE_MODULES = ("train", "evaluate")
__all__ = sorted(_API) + list(_CALLABLE_MODULES)


def __getattr__(name):
    import importlib
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    if name in _CALLABLE_MODULES:
        return importlib.import_module(f"arjax.{name}")
    raise AttributeError(f"module 'arjax' has no attribute {name!r}")
