"""The geofence: a box in local NED-origin coordinates (north, east, up), shared by mission
validation (the reference must stay inside) and the guard (the vehicle must stay inside)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Geofence:
    """Box in local NED-origin coordinates; ``None`` = unbounded on that side. Ground: up_min_m = 0."""
    north_min_m: float | None = None
    north_max_m: float | None = None
    east_min_m: float | None = None
    east_max_m: float | None = None
    up_min_m: float | None = 0.0
    up_max_m: float | None = None

    def first_outside(self, position_ned_m: np.ndarray, tol_m: float = 1e-6) -> int | None:
        """Index of the first row (north, east, down) outside the box, or None."""
        p = np.atleast_2d(np.asarray(position_ned_m, dtype=float))
        n, e, up = p[:, 0], p[:, 1], -p[:, 2]
        bad = np.zeros(len(p), dtype=bool)
        for value, lo, hi in ((n, self.north_min_m, self.north_max_m), (e, self.east_min_m, self.east_max_m),
                              (up, self.up_min_m, self.up_max_m)):
            if lo is not None:
                bad |= value < lo - tol_m
            if hi is not None:
                bad |= value > hi + tol_m
        idx = np.flatnonzero(bad)
        return int(idx[0]) if len(idx) else None

    def contains_ned(self, position_ned_m, margin_m: float = 0.0) -> bool:
        return self.first_outside(position_ned_m, tol_m=margin_m) is None

    def intersect(self, other: "Geofence") -> "Geofence":
        """The box inside both (None = unbounded on that side)."""
        def lo(a, b):
            return b if a is None else a if b is None else max(a, b)

        def hi(a, b):
            return b if a is None else a if b is None else min(a, b)
        return Geofence(lo(self.north_min_m, other.north_min_m), hi(self.north_max_m, other.north_max_m),
                        lo(self.east_min_m, other.east_min_m), hi(self.east_max_m, other.east_max_m),
                        lo(self.up_min_m, other.up_min_m), hi(self.up_max_m, other.up_max_m))

    def describe(self) -> str:
        def r(a, b):
            return f"[{'-inf' if a is None else a}, {'inf' if b is None else b}]"
        return (f"north {r(self.north_min_m, self.north_max_m)} m, east {r(self.east_min_m, self.east_max_m)} m, "
                f"up {r(self.up_min_m, self.up_max_m)} m")
