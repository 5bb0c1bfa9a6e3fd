"""The filament step and the plume concentration as fused loops over the live filaments (Numba, multi-threaded).

The same numerics as :mod:`plume_rl.physics.euler_maruyama` (explicit Euler advection by the bilinear flow, the random
walk, switching off, the releases) and :mod:`plume_rl.physics.gaussian_sum` (the sum of Gaussians), written as one
loop per plume over its ring slots. Switched-off slots cost nothing beyond a test, so a plume that is still spinning
up, or that has lost half its filaments past the region's edge, costs in proportion to its live filaments; and each
filament is read and written once per step instead of once per tensor operation.

**Random numbers.** The eager kernels draw the walk's normals with ``torch.randn`` from the plume's generator. These
loops instead draw one 64-bit key from that generator per step and make each filament's normal pair from
``(key, plume, slot)`` with a counter-based generator (SplitMix64 words into Marsaglia and Tsang's ziggurat, the
layer index from bits apart from the value's): the result does not depend on the number of threads, and a seeded
generator still gives the same plumes every run — but not the plumes of the eager kernels (their streams differ; the
statistics are the same, which the tests check).

Deterministic parts (advection, switching off, the releases' placement, the concentration) agree with the eager
kernels to float round-off (tested with the walk switched off). Concentration terms below ``exp(EXP_FLOOR)`` of their
amplitude are skipped instead of clamped (a difference below ``2e-35`` per filament).

Numba is optional: :data:`AVAILABLE` says whether it imported. The first call compiles the loops (about half a minute on
2 cores, said once on stderr), cached on disk afterwards (Numba's cache, next to this file or in
``NUMBA_CACHE_DIR``): later processes load them from there instead.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import torch

from plume_rl.physics.gaussian_sum import EXP_FLOOR

try:  # optional dependency: pip install "plume-rl[fast]"
    import numba
except ImportError:  # pragma: no cover - exercised where numba is missing
    numba = None

__all__ = [
    "AVAILABLE",
    "advance_on_grid_fused",
    "filament_concentration_fused",
    "upwind_substep_fused",
    "walk_normals",
]

#: Whether the fused kernels can run (Numba imported).
AVAILABLE: bool = numba is not None

_MASK64 = (1 << 64) - 1


def _jit(fn):  # noqa: ANN001, ANN202 - a Numba-compiled version of a loop, or the loop itself without Numba
    if numba is None:
        return fn
    return numba.njit(parallel=True, fastmath=False, cache=True, nogil=True)(fn)


_announced = False


def _compiled_on_disk(kernel) -> bool:  # noqa: ANN001 - a Numba dispatcher
    """Whether Numba's on-disk cache holds ``kernel`` (an index file; any doubt counts as yes, to stay quiet)."""
    try:
        cache = kernel._cache
        return os.path.exists(os.path.join(cache._cache_path, cache._impl.filename_base + ".nbi"))
    except AttributeError:  # another Numba's internals
        return True


def _announce(kernel) -> None:  # noqa: ANN001 - a Numba dispatcher
    """Says on stderr, once per process, that the fused loops are being compiled (not when they load from disk)."""
    global _announced
    if _announced or numba is None or kernel.signatures:
        return
    if not _compiled_on_disk(kernel):
        _announced = True
        print(
            "plume-rl: compiling the fused plume loops with Numba (once; cached for later runs)",
            file=sys.stderr,
            flush=True,
        )


def _on_torch_threads(kernel, *args):  # noqa: ANN001, ANN002, ANN202 - a compiled loop and its arguments
    """Runs ``kernel(*args)`` on torch's thread count (at most Numba's), and leaves torch's count as it found it.

    Numba's OpenMP layer sets the calling thread's OpenMP thread count before each parallel loop (to its own count,
    and to all the cores when it starts), and torch reads the same setting: without this, a one-thread process (a Ray
    trial, ``torch.set_num_threads(1)``) ran torch on two threads after its first fused step, and three such trials
    on two cores ran ~10x slower. The result does not depend on the thread count (see the module's docstring).
    """
    n = torch.get_num_threads()
    if numba is not None and numba.get_num_threads() != (m := min(n, numba.config.NUMBA_NUM_THREADS)):
        numba.set_num_threads(m)
    out = kernel(*args)
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return out


def _inline(fn):  # noqa: ANN001, ANN202 - a helper compiled into the loops that call it, or itself without Numba
    return fn if numba is None else numba.njit(inline="always", cache=True)(fn)


_prange = numba.prange if numba is not None else range


# ------------------------------------------------------------------------------------------------ random numbers
def _mix(z):  # noqa: ANN001, ANN202 - SplitMix64's finaliser (uint64 -> uint64)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


_mix = _inline(_mix)


def _ziggurat_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marsaglia and Tsang's (2000) 128-layer ziggurat for the standard normal: ``kn`` (int64), ``wn``, ``fn``."""
    m1, dn, vn = 2147483648.0, 3.442619855899, 9.91256303526217e-3
    tn = dn
    q = vn / math.exp(-0.5 * dn * dn)
    kn, wn, fn = np.zeros(128, np.int64), np.zeros(128), np.zeros(128)
    kn[0], kn[1] = int((dn / q) * m1), 0
    wn[0], wn[127] = q / m1, dn / m1
    fn[0], fn[127] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(126, 0, -1):
        dn = math.sqrt(-2.0 * math.log(vn / dn + math.exp(-0.5 * dn * dn)))
        kn[i + 1] = int((dn / tn) * m1)
        tn = dn
        fn[i] = math.exp(-0.5 * dn * dn)
        wn[i] = dn / m1
    return kn, wn, fn


_KN, _WN, _FN = _ziggurat_tables()
_ZIG_R = 3.442620  # the base layer's edge


def _normal(key, plume, slot, axis, kn, wn, fn):  # noqa: ANN001, ANN202 - one standard normal, by the ziggurat
    # The uniform 32-bit words come from SplitMix64 of (key, plume, slot, axis, attempt): a counter-based stream.
    base = key + np.uint64(plume) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(slot) * np.uint64(0xD1B54A32D192ED03)
    base = base + np.uint64(axis) * np.uint64(0x8CB92BA72F3D8DD7)
    attempt = np.uint64(0)
    while True:
        word = _mix(base + attempt * np.uint64(0xA0761D6478BD642F))
        attempt += np.uint64(1)
        hz = np.int64(np.int32(np.uint32(word & np.uint64(0xFFFFFFFF))))  # a signed 32-bit word
        iz = np.int64((word >> np.uint64(32)) & np.uint64(127))  # the layer, from bits the value does not use
        if abs(hz) < kn[iz]:
            return hz * wn[iz]  # inside a layer's rectangle: 98.8 % of draws
        u = np.float64(word >> np.uint64(40)) * (1.0 / 16777216.0) + (0.5 / 16777216.0)  # (0, 1), 24 bits
        if iz == 0:  # the tail beyond R (Marsaglia's method)
            while True:
                w2 = _mix(base + attempt * np.uint64(0xA0761D6478BD642F))
                attempt += np.uint64(1)
                u1 = (np.float64(w2 >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)
                u2 = (np.float64(w2 & np.uint64(0x1FFFFF)) + 0.5) * (1.0 / 2097152.0)
                x = -math.log(u1) / _ZIG_R
                y = -math.log(u2)
                if y + y >= x * x:
                    return _ZIG_R + x if hz > 0 else -_ZIG_R - x
        x = hz * wn[iz]
        if fn[iz] + u * (fn[iz - 1] - fn[iz]) < math.exp(-0.5 * x * x):  # in the wedge under the density
            return x


_normal = _inline(_normal)


def _normal_pair(key, plume, slot, kn, wn, fn):  # noqa: ANN001, ANN202 - two independent standard normals
    return _normal(key, plume, slot, 0, kn, wn, fn), _normal(key, plume, slot, 1, kn, wn, fn)


_normal_pair = _inline(_normal_pair)


def _normals(key, rows, cols, kn, wn, fn):  # noqa: ANN001, ANN202
    out = np.empty((rows, cols, 2), dtype=np.float64)
    for b in _prange(rows):
        for i in range(cols):
            out[b, i, 0], out[b, i, 1] = _normal_pair(key, b, i, kn, wn, fn)
    return out


_normals = _jit(_normals)


def walk_normals(key: int, plumes: int, slots: int) -> torch.Tensor:
    """The normal pairs the fused step gives plume ``b``'s slot ``i`` for a step keyed ``key``, ``(B, N, 2)``.

    Slots ``N, N + 1, ...`` of a plume are its releases of the step (``n_new`` of them). For tests and statistics.
    """
    return torch.from_numpy(_on_torch_threads(_normals, np.uint64(key & _MASK64), plumes, slots, _KN, _WN, _FN))


# ------------------------------------------------------------------------------------------------ the step
def _bilinear(uv, b, x, y, ox, oy, sx, sy, hi_x, hi_y, cell_x, cell_y):  # noqa: ANN001, ANN202 - (u, v), float32
    # Grid coordinates clamped to the grid (constant extrapolation), the cell's lower-left node at most (nx-2, ny-2).
    zero = np.float32(0.0)
    fx = min(max((x - ox) / sx, zero), hi_x)
    fy = min(max((y - oy) / sy, zero), hi_y)
    i0 = min(np.float32(math.floor(fx)), cell_x)
    j0 = min(np.float32(math.floor(fy)), cell_y)
    wx, wy = fx - i0, fy - j0
    i, j = int(i0), int(j0)
    f00, f01, f10, f11 = uv[b, 0, j, i], uv[b, 0, j, i + 1], uv[b, 0, j + 1, i], uv[b, 0, j + 1, i + 1]
    gx = f01 - f00
    u = f00 + gx * wx + ((f10 - f00) + ((f11 - f10) - gx) * wx) * wy
    f00, f01, f10, f11 = uv[b, 1, j, i], uv[b, 1, j, i + 1], uv[b, 1, j + 1, i], uv[b, 1, j + 1, i + 1]
    gx = f01 - f00
    v = f00 + gx * wx + ((f10 - f00) + ((f11 - f10) - gx) * wx) * wy
    return u, v


_bilinear = _inline(_bilinear)


def _advance(  # noqa: ANN001, ANN202, PLR0913 - every scalar float32, so that the loop computes in float32
    pos, age, active, uv, src, slot, key, walk_on, dt, spread, sigma, bounds, grid, n_new, kn, wn, fn
):
    bsz, n = age.shape
    ny, nx = uv.shape[2], uv.shape[3]
    x_lo, x_hi, y_lo, y_hi = bounds[0], bounds[1], bounds[2], bounds[3]
    ox, oy, sx, sy = grid[0], grid[1], grid[2], grid[3]
    hi_x, hi_y = np.float32(nx - 1), np.float32(ny - 1)
    cell_x, cell_y = np.float32(nx - 2), np.float32(ny - 2)
    out_pos = np.empty_like(pos)
    out_age = np.empty_like(age)
    out_active = np.empty_like(active)
    for b in _prange(bsz):
        for i in range(n):
            out_age[b, i] = age[b, i] + dt
            if not active[b, i]:
                out_pos[b, i, 0] = pos[b, i, 0]
                out_pos[b, i, 1] = pos[b, i, 1]
                out_active[b, i] = False
                continue
            x, y = pos[b, i, 0], pos[b, i, 1]
            u, v = _bilinear(uv, b, x, y, ox, oy, sx, sy, hi_x, hi_y, cell_x, cell_y)
            x = x + u * dt
            y = y + v * dt
            if walk_on:
                zx, zy = _normal_pair(key, b, i, kn, wn, fn)
                x = x + np.float32(zx) * spread
                y = y + np.float32(zy) * spread
            out_pos[b, i, 0] = x
            out_pos[b, i, 1] = y
            out_active[b, i] = (x >= x_lo) and (x <= x_hi) and (y >= y_lo) and (y <= y_hi)
        # The releases of the step, spread over it (oldest first) into the ring's oldest slots from the pointer.
        sxb, syb = src[b, 0], src[b, 1]
        su, sv = _bilinear(uv, b, sxb, syb, ox, oy, sx, sy, hi_x, hi_y, cell_x, cell_y)
        for k in range(n_new):
            a = np.float32(n_new - k) * (dt / np.float32(n_new))
            s = (slot[b] + k) % n
            px = sxb + su * a
            py = syb + sv * a
            if walk_on:
                zx, zy = _normal_pair(key, b, n + k, kn, wn, fn)
                w = sigma * np.float32(math.sqrt(a))
                px = px + w * np.float32(zx)
                py = py + w * np.float32(zy)
            out_pos[b, s, 0] = px
            out_pos[b, s, 1] = py
            out_age[b, s] = a
            out_active[b, s] = True
    return out_pos, out_age, out_active


_advance = _jit(_advance)


def advance_on_grid_fused(
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    uv: torch.Tensor,
    src: torch.Tensor,
    slot: torch.Tensor,
    key: int,
    *,
    dt: float,
    sigma: float,
    bounds: tuple[float, float, float, float],
    origin: tuple[float, float],
    spacing: tuple[float, float],
    n_new: int,
    walk: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One filament step on a gridded flow, releases included, in one pass (see the module docstring).

    Args:
        pos: Filament positions (m), shape ``(B, N, 2)``, float32, CPU.
        age: Filament ages (s), shape ``(B, N)``.
        active: Whether each slot holds a filament, shape ``(B, N)``.
        uv: Flow velocity on the grid (m/s), shape ``(B, 2, ny, nx)``.
        src: Source positions (m), shape ``(B, 2)``.
        slot: Each ring's next slot, shape ``(B,)`` (int64).
        key: The step's random key (an integer drawn from the plume's generator).
        dt: Step (s).
        sigma: Dispersion ``σ_n`` (m/√s).
        bounds: ``(x_lo, x_hi, y_lo, y_hi)`` (m); filaments outside are switched off.
        origin: Grid origin (m).
        spacing: Grid spacing (m).
        n_new: Filaments released per step.
        walk: Add the random walk (``False``: the deterministic part alone, for tests).

    Returns:
        The new ``pos``, ``age`` and ``active`` (the inputs are not modified).
    """
    f32 = np.float32
    _announce(_advance)
    out = _on_torch_threads(
        _advance,
        pos.detach().contiguous().numpy(),
        age.detach().contiguous().numpy(),
        active.detach().contiguous().numpy(),
        uv.detach().contiguous().numpy(),
        src.detach().contiguous().numpy(),
        slot.detach().contiguous().numpy(),
        np.uint64(key & _MASK64),
        bool(walk),
        f32(dt),
        f32(sigma * math.sqrt(dt)),
        f32(sigma),
        np.asarray(bounds, dtype=np.float32),
        np.asarray([origin[0], origin[1], spacing[0], spacing[1]], dtype=np.float32),
        int(n_new),
        _KN,
        _WN,
        _FN,
    )
    return tuple(torch.from_numpy(a) for a in out)  # type: ignore[return-value]


# ------------------------------------------------------------------------------------------------ concentration
def _concentration(points, pos, age, active, s0sq, gamma, q, floor):  # noqa: ANN001, ANN202
    bsz, k = points.shape[0], points.shape[1]
    n = age.shape[1]
    out = np.zeros((bsz, k), dtype=points.dtype)
    amp = q / (2.0 * math.pi)
    for b in _prange(bsz):
        for p in range(k):
            px, py = points[b, p, 0], points[b, p, 1]
            acc = 0.0
            for i in range(n):
                if not active[b, i]:
                    continue
                inv = 1.0 / (s0sq + gamma * age[b, i])
                dx = px - pos[b, i, 0]
                dy = py - pos[b, i, 1]
                e = -0.5 * (dx * dx + dy * dy) * inv
                if e > floor:
                    acc += inv * math.exp(e)
            out[b, p] = amp * acc
    return out


_concentration = _jit(_concentration)


def filament_concentration_fused(
    points: torch.Tensor,
    pos: torch.Tensor,
    age: torch.Tensor,
    active: torch.Tensor,
    s0sq: float,
    gamma: float,
    q: float,
) -> torch.Tensor:
    """:func:`~plume_rl.physics.gaussian_sum.filament_concentration` as one loop over the live filaments.

    Args:
        points: Query positions (m), shape ``(B, P, 2)``, CPU.
        pos: Filament centres (m), shape ``(B, N, 2)``.
        age: Filament ages (s), shape ``(B, N)``.
        active: Whether each slot holds a filament, shape ``(B, N)``.
        s0sq: Variance ``σ_0²`` of a new filament (m²).
        gamma: Growth ``γ`` of the variance with age (m²/s).
        q: Amount ``Q`` per filament.

    Returns:
        Concentration, shape ``(B, P)``.
    """
    _announce(_concentration)
    out = _on_torch_threads(
        _concentration,
        points.detach().contiguous().numpy(),
        pos.detach().contiguous().numpy(),
        age.detach().contiguous().numpy(),
        active.detach().contiguous().numpy(),
        float(s0sq),
        float(gamma),
        float(q),
        float(EXP_FLOOR),
    )
    return torch.from_numpy(out)


# ------------------------------------------------------------------------------------------------ the flow's sub-step
def _upwind(uv, boundary, ax, ay, bx, by):  # noqa: ANN001, ANN202 - float32 throughout (vectorises along x)
    bsz, c, ny, nx = uv.shape
    out = np.empty_like(boundary)
    two = np.float32(2.0)
    for b in _prange(bsz):
        out[b] = boundary[b]
        for ch in range(c):
            f = uv[b, ch]
            o = out[b, ch]
            for j in range(1, ny - 1):
                for i in range(1, nx - 1):
                    u = uv[b, 0, j, i]
                    v = uv[b, 1, j, i]
                    ctr = f[j, i]
                    east, west = f[j, i + 1], f[j, i - 1]
                    north, south = f[j + 1, i], f[j - 1, i]
                    lap_x = (east + west) - two * ctr
                    lap_y = (north + south) - two * ctr
                    new = ctr + (ax + bx * abs(u)) * lap_x + (ay + by * abs(v)) * lap_y
                    o[j, i] = new - bx * u * (east - west) - by * v * (north - south)
    return out


_upwind = _jit(_upwind)


def upwind_substep_fused(
    uv: torch.Tensor, boundary: torch.Tensor, ax: float, ay: float, bx: float, by: float
) -> torch.Tensor:
    """:func:`~plume_rl.physics.flow.upwind_substep` as one loop over the grid nodes (same maths, to round-off).

    A ``stencil`` for :meth:`~plume_rl.physics.flow.FarrellFlow.step_with`; returns a new tensor.
    """
    _announce(_upwind)
    out = _on_torch_threads(
        _upwind,
        uv.detach().contiguous().numpy(),
        boundary.detach().contiguous().numpy(),
        np.float32(ax),
        np.float32(ay),
        np.float32(bx),
        np.float32(by),
    )
    return torch.from_numpy(out)
