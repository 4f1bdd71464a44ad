"""Contacts from a force or PDC signal, for recordings without events (presses).

A contact starts where the signal rises ``threshold`` above its no-contact level and ends where
it falls back under ``release`` (hysteresis, so noise at the threshold does not split one press
into many); contacts shorter than ``min_contact_s`` are dropped and ones separated by less than
``min_gap_s`` merged. Each contact gets the no-contact window of ``tare_s`` that ends
``guard_s`` before it, when that window lies wholly after the previous contact (BioTac
baselines drift, so each contact is tared from the window next to it; docs/sources.md, BioTac).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Contact:
    start_ns: int
    end_ns: int
    tare: tuple[int, int] | None        # the no-contact window before it, or None


def rest_level(t_ns: np.ndarray, x: np.ndarray, rest_s: float) -> np.ndarray:
    """The no-contact level: the median over the recording's first ``rest_s`` seconds."""
    first = t_ns <= t_ns[0] + int(rest_s * 1e9)
    return np.median(x[first], axis=0)


def segment(t_ns: np.ndarray, signal: np.ndarray, *, threshold: float, release: float | None,
            min_contact_s: float, min_gap_s: float, tare_s: float, guard_s: float
            ) -> list[Contact]:
    """Contacts where ``signal`` (already relative to its no-contact level) exceeds
    ``threshold``; see the module docstring."""
    release = threshold / 2 if release is None else release
    if not 0 <= release <= threshold:
        raise ValueError(f"release {release} must lie in [0, threshold {threshold}]")
    above = signal > threshold
    spans: list[list[int]] = []
    i, n = 0, len(signal)
    while i < n:
        if not above[i]:
            i += 1
            continue
        a = i
        while a > 0 and signal[a - 1] > release:    # back to where it left the release level
            a -= 1
        b = i
        while b + 1 < n and signal[b + 1] > release:
            b += 1
        spans.append([a, b])
        i = b + 1
    merged: list[list[int]] = []
    gap = int(min_gap_s * 1e9)
    for a, b in spans:
        if merged and t_ns[a] - t_ns[merged[-1][1]] < gap:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    keep = [(a, b) for a, b in merged if t_ns[b] - t_ns[a] >= int(min_contact_s * 1e9)]
    out = []
    prev_end = None
    for a, b in keep:
        hi = int(t_ns[a]) - int(guard_s * 1e9)
        lo = hi - int(tare_s * 1e9)
        ok = lo >= int(t_ns[0]) and (prev_end is None or lo > prev_end + int(guard_s * 1e9))
        out.append(Contact(int(t_ns[a]), int(t_ns[b]), (lo, hi) if ok else None))
        prev_end = int(t_ns[b])
    return out
