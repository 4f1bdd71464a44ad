"""The mfm stage engine: stages, DAG, hashing, run-cache, lock, runner, executors and CLI.

It knows nothing about tactile sensors or ropes; the science lives in ``stages/``.
"""

from .errors import MFMError
from .registry import stage

__all__ = ["Context", "MFMError", "stage"]


def __getattr__(name: str) -> object:  # Context pulls in logging and executors: only on demand
    if name == "Context":
        from .context import Context

        return Context
    raise AttributeError(name)
