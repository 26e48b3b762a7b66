"""Deterministic random generators keyed by name.

Every random stage of the toolkit (surface sampling, noise, synthetic scenes) draws from a
generator derived from the run's integer seed and a string key naming the stage and sample,
e.g. ``rng_for(0, "sdf/obman/test/00001234/hand")``. The derivation hashes both with SHA-256
(never Python's ``hash()``, which is salted per process), so the same seed and key give the
same stream in every process, on every platform, in any order of execution.
"""

from __future__ import annotations

import hashlib

import numpy as np

__all__ = ["rng_for", "seed_for"]


def seed_for(seed: int, key: str) -> int:
    """Return the 128-bit integer entropy derived from ``seed`` and ``key``.

    Parameters
    ----------
    seed : int
        The run's seed (any integer, negative allowed).
    key : str
        A name for the stream; different keys give independent streams.

    Returns
    -------
    int
        A non-negative integer below 2**128.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if not isinstance(key, str):
        raise TypeError(f"key must be a str, got {type(key).__name__}")
    # The separator cannot occur in the decimal seed, so (seed, key) pairs never collide
    # by concatenation (e.g. seed 1 key "2x" vs seed 12 key "x").
    digest = hashlib.sha256(f"{int(seed)}\x1f{key}".encode("utf-8")).digest()
    return int.from_bytes(digest[:16], "little")


def rng_for(seed: int, key: str) -> np.random.Generator:
    """Return a numpy Generator (PCG64) determined only by ``seed`` and ``key``.

    Parameters
    ----------
    seed : int
        The run's seed.
    key : str
        A name for the stream (stage and sample id).

    Returns
    -------
    numpy.random.Generator
        A fresh generator; calling again with the same arguments restarts the same stream.

    Examples
    --------
    >>> a = rng_for(0, "hand").random(3)
    >>> b = rng_for(0, "hand").random(3)
    >>> bool((a == b).all())
    True
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed_for(seed, key))))
