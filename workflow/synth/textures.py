"""Procedural textures: albedo (linear RGB in [0, 1]) as a function of surface coordinates.

Every texture is a small frozen dataclass with ``albedo(uv, p) -> (N, 3)``: ``uv`` (N, 2) are
millimetres in the surface's own parametrisation (a rectangle's axes, a sphere's longitude/latitude
arc lengths), ``p`` (N, 3) is the hit point in the primitive's local frame (mm, for solid 3D
textures). All randomness comes from an integer hash of lattice coordinates and ``seed``, so the
same seed gives the same texture on every machine.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

_PRIMES = (np.uint32(0x8DA6B343), np.uint32(0xD8163841), np.uint32(0xCB1AB31F))


def hash01(*coords: np.ndarray, seed: int = 0) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) for integer lattice coordinates."""
    h = np.full(np.shape(coords[0]), np.uint32((seed * 0x9E3779B1 + 0x7F4A7C15) & 0xFFFFFFFF))
    for c, prime in zip(coords, _PRIMES):
        h ^= np.asarray(c).astype(np.int64).astype(np.uint32) * prime
        h ^= h >> np.uint32(15)
        h *= np.uint32(0x2C1B3C6D)
        h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return h.astype(np.float64) * (1.0 / 4294967296.0)


_PERIOD = {2: 256, 3: 32}  # lattice period of the value tables (cells); tables fit in cache


@lru_cache(maxsize=64)
def _table(dim: int, seed: int) -> np.ndarray:
    n = _PERIOD[dim]
    return np.random.default_rng([dim, seed]).random(n ** dim, dtype=np.float32)


@njit(cache=True)
def _noise_sum(p, tables, n, scales, offsets, amps):
    """sum_k amps[k] * noise_k(p * scales[k] + offsets[k]) per row of ``p`` (N, d), noise_k
    interpolating ``tables[k]``; the arithmetic (float64 weights, float32 table differences) and
    its order are those of the array formulation this loop replaced, so values are unchanged."""
    npts, d = p.shape
    out = np.zeros(npts)
    mask = n - 1
    for j in range(npts):
        total = 0.0
        for k in range(len(scales)):
            tab = tables[k]
            if d == 2:
                q0 = p[j, 0] * scales[k] + offsets[k]
                q1 = p[j, 1] * scales[k] + offsets[k]
                f0, f1 = np.floor(q0), np.floor(q1)
                w0 = (q0 - f0) * (q0 - f0) * (3.0 - 2.0 * (q0 - f0))
                w1 = (q1 - f1) * (q1 - f1) * (3.0 - 2.0 * (q1 - f1))
                i0, i1 = np.int64(f0) & mask, np.int64(f1) & mask
                j0, j1 = (i0 + 1) & mask, (i1 + 1) & mask
                r0, r1 = i1 * n, j1 * n
                a = tab[r0 + i0] + w0 * (tab[r0 + j0] - tab[r0 + i0])
                b = tab[r1 + i0] + w0 * (tab[r1 + j0] - tab[r1 + i0])
                v = a + w1 * (b - a)
            else:
                q = np.empty(3)
                w = np.empty(3)
                lo = np.empty(3, np.int64)
                hi = np.empty(3, np.int64)
                for c in range(3):
                    q[c] = p[j, c] * scales[k] + offsets[k]
                    fl = np.floor(q[c])
                    f = q[c] - fl
                    w[c] = f * f * (3.0 - 2.0 * f)
                    lo[c] = np.int64(fl) & mask
                    hi[c] = (lo[c] + 1) & mask
                v = 0.0
                for corner in range(8):
                    bx, by, bz = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
                    flat = (((hi[2] if bz else lo[2]) * n + (hi[1] if by else lo[1])) * n
                            + (hi[0] if bx else lo[0]))
                    weight = ((w[0] if bx else 1 - w[0]) * (w[1] if by else 1 - w[1])
                              * (w[2] if bz else 1 - w[2]))
                    v += weight * tab[flat]
            total += amps[k] * v
        out[j] = total
    return out


@lru_cache(maxsize=64)
def _tables(dim: int, seeds: tuple) -> np.ndarray:
    return np.stack([_table(dim, s) for s in seeds])


def value_noise(p: np.ndarray, seed: int = 0) -> np.ndarray:
    """Smooth value noise in [0, 1] on a unit lattice; ``p`` is (N, d), d = 2 or 3.

    Lattice values come from a seeded random table (period 256 cells in 2D, 32 in 3D; every
    octave of :func:`fbm` uses its own table, so the repetition is not visible),
    blended with the smoothstep weight ``3f^2 - 2f^3``.
    """
    p = np.ascontiguousarray(p, dtype=np.float64)
    d = p.shape[1]
    one = np.ones(1)
    return _noise_sum(p, _tables(d, (seed,)), _PERIOD[d], one, np.zeros(1), one)


def fbm(p: np.ndarray, octaves: int = 4, seed: int = 0, gain: float = 0.5) -> np.ndarray:
    """Fractal sum of value noise, normalised to [0, 1]; lattice unit = coarsest feature size.
    Octave k is ``value_noise(p * 2^k + 17.31 k, seed + 101 k)`` with weight ``gain^k``."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    d = p.shape[1]
    amps = np.empty(octaves)
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        amps[k] = amp
        norm += amp
        amp *= gain
    ks = np.arange(octaves)
    total = _noise_sum(p, _tables(d, tuple(seed + 101 * k for k in range(octaves))), _PERIOD[d],
                       2.0 ** ks.astype(np.float64), 17.31 * ks, amps)
    return total / norm


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _mix(lo, hi, t: np.ndarray) -> np.ndarray:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return lo + (hi - lo) * t[:, None]


@dataclass(frozen=True)
class Solid:
    """Uniform colour (an untextured 'Mondrian' surface)."""

    rgb: tuple = (0.6, 0.6, 0.6)

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.rgb, float), (len(uv), 3)).copy()


@dataclass(frozen=True)
class Checkerboard:
    """A printed calibration board on a rectangle centred on the board.

    The inner-corner grid is centred on the rectangle; corner (i, j) (i along u, j along v) lies
    at ``uv = ((i - (nx - 1) / 2) * square, (j - (ny - 1) / 2) * square)``. Outside the
    ``(nx + 1) x (ny + 1)`` squares the board is white (the margin). The square at the first inner
    corner's upper-left is black.
    """

    inner_corners: tuple = (9, 6)
    square_mm: float = 25.0
    black: float = 0.04
    white: float = 0.85

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        nx, ny = self.inner_corners
        a = uv[:, 0] / self.square_mm + (nx + 1) / 2.0
        b = uv[:, 1] / self.square_mm + (ny + 1) / 2.0
        ia, ib = np.floor(a), np.floor(b)
        inside = (ia >= 0) & (ia <= nx) & (ib >= 0) & (ib <= ny)
        black = inside & ((ia + ib) % 2 == 0)
        g = np.where(black, self.black, self.white)
        return np.repeat(g[:, None], 3, axis=1)


@dataclass(frozen=True)
class Noise:
    """Multi-scale value noise between two colours (a 'random texture' for matcher tests)."""

    rgb_lo: tuple = (0.1, 0.1, 0.1)
    rgb_hi: tuple = (0.9, 0.9, 0.9)
    scale_mm: float = 8.0
    octaves: int = 4
    seed: int = 0

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        t = fbm(uv / self.scale_mm, self.octaves, self.seed)
        t = np.clip((t - 0.5) * 2.2 + 0.5, 0.0, 1.0)  # stretch: fbm clusters around 0.5
        return _mix(self.rgb_lo, self.rgb_hi, t)


@dataclass(frozen=True)
class Speckle3D:
    """Solid (3D) multi-scale noise with dark speckles: paint or ceramic for curved surfaces."""

    rgb_lo: tuple = (0.15, 0.2, 0.35)
    rgb_hi: tuple = (0.55, 0.65, 0.8)
    scale_mm: float = 12.0
    seed: int = 0

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        q = p / self.scale_mm
        t = np.clip((fbm(q, 4, self.seed) - 0.5) * 2.5 + 0.5, 0.0, 1.0)
        spots = _smoothstep(0.72, 0.86, value_noise(q * 3.1, seed=self.seed + 7))
        return _mix(self.rgb_lo, self.rgb_hi, t) * (1.0 - 0.55 * spots)[:, None]


@dataclass(frozen=True)
class Wood:
    """Wooden floor: staggered planks with grain, per-plank tint and dark joints."""

    plank_width_mm: float = 140.0
    plank_length_mm: float = 1100.0
    seed: int = 0

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        w, length = self.plank_width_mm, self.plank_length_mm
        row = np.floor(uv[:, 1] / w)
        shift = hash01(row, seed=self.seed) * length
        col = np.floor((uv[:, 0] + shift) / length)
        h = hash01(row, col, seed=self.seed + 1)
        along = uv[:, 0] + shift - col * length           # 0..length within the plank
        across = uv[:, 1] - row * w                        # 0..w
        warp = fbm(np.stack([along / 300.0, across / 60.0 + 13 * h], 1), 3, self.seed + 2)
        rings = 0.5 + 0.5 * np.sin(across * 0.45 + 9.0 * warp + 40.0 * h)
        fibre = fbm(np.stack([along / 40.0, across / 1.5], 1), 3, self.seed + 3)
        t = 0.5 * rings ** 2 + 0.5 * fibre
        base = np.array([0.50, 0.30, 0.15]) * (0.75 + 0.5 * h)[:, None]
        out = base * (0.7 + 0.5 * t)[:, None]
        joint = (np.minimum(across, w - across) < 1.2) | (np.minimum(along, length - along) < 1.2)
        out[joint] *= 0.3
        return np.clip(out, 0.0, 1.0)


@dataclass(frozen=True)
class Concrete:
    """Grey concrete/plaster: low-contrast multi-scale mottling and small dark pores."""

    rgb: tuple = (0.42, 0.41, 0.39)
    seed: int = 0

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        t = fbm(uv / 90.0, 5, self.seed)
        fine = value_noise(uv / 2.5, seed=self.seed + 5)
        pores = _smoothstep(0.8, 0.92, value_noise(uv / 4.0, seed=self.seed + 9))
        g = (0.75 + 0.5 * t + 0.12 * (fine - 0.5)) * (1.0 - 0.4 * pores)
        return np.clip(np.asarray(self.rgb, float) * g[:, None], 0.0, 1.0)


@dataclass(frozen=True)
class Cardboard:
    """Kraft cardboard with printed dark ink: blocks, stripes and dots (a shipping box)."""

    seed: int = 0
    ink: tuple = (0.05, 0.06, 0.09)

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        fibre = fbm(np.stack([uv[:, 0] / 25.0, uv[:, 1] / 4.0], 1), 4, self.seed)
        out = np.array([0.62, 0.45, 0.28]) * (0.8 + 0.4 * fibre)[:, None]
        # printed pattern: on a 12 mm grid, each cell is blank, a stripe block or a dot
        cell = np.floor(uv / 12.0)
        f = uv / 12.0 - cell
        kind = hash01(cell[:, 0], cell[:, 1], seed=self.seed + 1)
        stripes = (kind < 0.25) & (np.sin(f[:, 0] * np.pi * 6) > 0.2)
        r = np.hypot(f[:, 0] - 0.5, f[:, 1] - 0.5)
        dots = (kind >= 0.25) & (kind < 0.45) & (r < 0.3)
        big = np.floor(uv / 48.0)
        blocks = hash01(big[:, 0], big[:, 1], seed=self.seed + 2) < 0.12
        ink = stripes | dots | blocks
        out[ink] = np.asarray(self.ink) * (0.8 + 0.4 * fibre[ink])[:, None]
        return np.clip(out, 0.0, 1.0)


@dataclass(frozen=True)
class Brushed:
    """Brushed metal or anodised plate: anisotropic streaks along u plus faint blotches."""

    rgb: tuple = (0.55, 0.57, 0.6)
    seed: int = 0

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        streak = fbm(np.stack([uv[:, 0] / 60.0, uv[:, 1] / 0.8], 1), 4, self.seed)
        blotch = fbm(uv / 20.0, 3, self.seed + 1)
        g = 0.6 + 0.5 * streak + 0.35 * (blotch - 0.5)
        return np.clip(np.asarray(self.rgb, float) * g[:, None], 0.0, 1.0)


@dataclass(frozen=True)
class GaussianSpot:
    """A smooth bright spot (sigma in mm) at uv = (0, 0) on a dark ground (for centroid tests)."""

    sigma_mm: float = 2.0
    peak: float = 1.0
    ground: float = 0.0

    def albedo(self, uv: np.ndarray, p: np.ndarray) -> np.ndarray:
        g = self.ground + (self.peak - self.ground) * np.exp(
            -0.5 * (uv[:, 0] ** 2 + uv[:, 1] ** 2) / self.sigma_mm ** 2)
        return np.repeat(g[:, None], 3, axis=1)


TEXTURES = {cls.__name__.lower(): cls for cls in
            (Solid, Checkerboard, Noise, Speckle3D, Wood, Concrete, Cardboard, Brushed,
             GaussianSpot)}
