"""`SignalSet`: named signals on a uniform time base — what every stage of ehafdi passes on.

Values are ``(signals, samples)`` for one run or ``(runs, signals, samples)`` for a batch.
Sample ``k`` is at time ``t0 + k*dt``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from ehafdi.errors import ConfigError

__all__ = ["SignalSet"]


@dataclass(frozen=True, eq=False)
class SignalSet:
    """Named signals sampled every ``dt`` seconds from ``t0``.

    Parameters
    ----------
    names
        Signal names, one per row of ``values``.
    values
        Array of shape ``(n_signals, n_samples)`` (one run) or ``(n_runs, n_signals, n_samples)``.
    dt
        Sample period [s].
    t0
        Time of sample 0 [s].

    ``signals[name]`` gives a read-only view of shape ``(n_samples,)`` or ``(n_runs, n_samples)``;
    ``dict(signals.items())`` (or :meth:`as_dict`) is the ``name -> array`` mapping a compiled
    hypothesis takes. (``values`` is the 2-D/3-D array, so this is not a ``Mapping`` subclass.)
    """

    names: tuple[str, ...]
    values: np.ndarray
    dt: float
    t0: float = 0.0

    def __post_init__(self) -> None:
        names = tuple(self.names)
        object.__setattr__(self, "names", names)
        values = np.asarray(self.values)
        if values.ndim not in (2, 3):
            raise ConfigError(
                f"SignalSet values must have shape (signals, samples) or (runs, signals, samples), "
                f"got shape {values.shape}"
            )
        if values.shape[-2] != len(names):
            raise ConfigError(
                f"SignalSet has {len(names)} names {names} but values hold "
                f"{values.shape[-2]} signals (shape {values.shape})"
            )
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ConfigError(f"SignalSet has duplicate signal names {dup}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ConfigError(f"SignalSet dt must be a positive number of seconds, got {self.dt!r}")
        values.setflags(write=False)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    # Mapping-like access ----------------------------------------------------------------------
    def __getitem__(self, name: str) -> np.ndarray:
        try:
            i = self._index[name]  # type: ignore[attr-defined]
        except KeyError:
            raise KeyError(f"no signal {name!r}; signals are {list(self.names)}") from None
        return self.values[..., i, :]

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name: object) -> bool:
        return name in self._index  # type: ignore[attr-defined]

    def keys(self) -> tuple[str, ...]:
        """Signal names."""
        return self.names

    def items(self) -> Iterator[tuple[str, np.ndarray]]:
        """``(name, view)`` pairs."""
        return ((n, self[n]) for n in self.names)

    def as_dict(self) -> dict[str, np.ndarray]:
        """A ``name -> view`` dict."""
        return dict(self.items())

    # Shape --------------------------------------------------------------------------------------
    @property
    def batched(self) -> bool:
        """True when values carry a leading runs axis."""
        return self.values.ndim == 3

    @property
    def n_runs(self) -> int:
        """Number of runs (1 for an unbatched set)."""
        return self.values.shape[0] if self.batched else 1

    @property
    def n_samples(self) -> int:
        """Number of samples per signal."""
        return self.values.shape[-1]

    @property
    def rate(self) -> float:
        """Sample rate [Hz]."""
        return 1.0 / self.dt

    @property
    def time(self) -> np.ndarray:
        """Sample times, shape ``(n_samples,)`` [s]."""
        return self.t0 + self.dt * np.arange(self.n_samples)

    # Derived sets -------------------------------------------------------------------------------
    def select(self, names: Sequence[str]) -> SignalSet:
        """The signals ``names`` only, in that order."""
        for n in names:
            if n not in self._index:  # type: ignore[attr-defined]
                raise KeyError(f"no signal {n!r}; signals are {list(self.names)}")
        idx = [self._index[n] for n in names]  # type: ignore[attr-defined]
        return SignalSet(tuple(names), self.values[..., idx, :], self.dt, self.t0)

    def run(self, r: int) -> SignalSet:
        """Run ``r`` of a batch, as an unbatched set."""
        if not self.batched:
            raise ConfigError("SignalSet.run() needs a batched set")
        return SignalSet(self.names, self.values[r], self.dt, self.t0)

    def index_of(self, t: float) -> int:
        """Index of the first sample at or after time ``t`` (tolerant to float rounding)."""
        return int(np.ceil((t - self.t0) / self.dt - 1e-9))

    def window(self, t_start: float, t_end: float) -> slice:
        """Sample slice for the half-open time window ``[t_start, t_end)``."""
        return slice(max(self.index_of(t_start), 0), min(self.index_of(t_end), self.n_samples))

    @staticmethod
    def stack(sets: Sequence[SignalSet]) -> SignalSet:
        """Concatenate batched (or single-run) sets with the same signals along the runs axis."""
        if not sets:
            raise ConfigError("SignalSet.stack() needs at least one set")
        first = sets[0]
        for s in sets[1:]:
            if s.names != first.names or s.dt != first.dt or s.t0 != first.t0:
                raise ConfigError("SignalSet.stack(): sets differ in names or time base")
        vals = [s.values if s.batched else s.values[None] for s in sets]
        return SignalSet(first.names, np.concatenate(vals, axis=0), first.dt, first.t0)

    @staticmethod
    def merge(sets: Sequence[SignalSet]) -> SignalSet:
        """Put the signals of several sets with the same time base and runs side by side."""
        if not sets:
            raise ConfigError("SignalSet.merge() needs at least one set")
        first = sets[0]
        for s in sets[1:]:
            same_base = s.dt == first.dt and s.t0 == first.t0 and s.n_samples == first.n_samples
            if not same_base or s.values.shape[:-2] != first.values.shape[:-2]:
                raise ConfigError("SignalSet.merge(): sets differ in time base or runs")
        names = tuple(n for s in sets for n in s.names)
        return SignalSet(
            names, np.concatenate([s.values for s in sets], axis=-2), first.dt, first.t0
        )

    def __repr__(self) -> str:
        shape = "x".join(str(d) for d in self.values.shape)
        return f"SignalSet({list(self.names)}, {shape}, dt={self.dt:g}, t0={self.t0:g})"
