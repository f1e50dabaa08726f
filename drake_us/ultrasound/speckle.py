"""Tissue-attached random scatterer field.

Speckle belongs to the tissue: the complex scattering amplitude at a point is a deterministic
function of the point's undeformed position in S (and the patient's seed), so a small probe motion
samples almost the same values and the speckle pattern moves with the anatomy.

The field is a periodic 32³ lattice tile (cell ``CELL_M``; 512 KiB, cache resident) of smoothed
complex circular Gaussian noise (unit mean power) plus a smoother real Gaussian channel for the
log-normal texture. Space is cut into tile-sized blocks; each block reads the tile at an offset
hashed from the block index and the seed, so the field does not repeat. Lookup is nearest-cell (the
smoothing, about one cell, keeps it continuous enough for sub-cell moves).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

#: Lattice cell of the scatterer field, m.
CELL_M = 0.25e-3
TILE_BITS = 5
TILE = 1 << TILE_BITS
_MASK = TILE - 1


def _smooth_periodic(x: NDArray[np.complex128], sigma_cells: float) -> NDArray[np.complex128]:
    k = np.fft.fftfreq(TILE)
    kx, ky, kz = np.meshgrid(k, k, k, indexing="ij")
    h = np.exp(-2.0 * (np.pi * sigma_cells) ** 2 * (kx**2 + ky**2 + kz**2))
    return np.fft.ifftn(np.fft.fftn(x) * h)


@lru_cache(maxsize=1)
def scatterer_tile() -> NDArray[np.float32]:
    """The tile, ``[TILE³, 4]`` float32: (re, im) of the complex field, texture, unused (0).

    The complex channels have E|g|² = 1 (E re² = E im² = 1/2); the texture channel is N(0, 1)
    marginally. Fixed (seed 0): per-patient variation comes from the hashed block offsets. Rows
    are 16 bytes so that a lookup is one 1-D gather of complex128 (much faster than a row take).
    """
    rng = np.random.default_rng(0)
    shape = (TILE, TILE, TILE)
    g = _smooth_periodic(rng.normal(size=shape) + 1j * rng.normal(size=shape), 1.0)
    g /= np.sqrt(np.mean(np.abs(g) ** 2))
    t = _smooth_periodic(rng.normal(size=shape).astype(np.complex128), 3.0).real
    t = (t - t.mean()) / t.std()
    out = np.stack([g.real, g.imag, t, np.zeros_like(t)], axis=-1).reshape(-1, 4)
    return np.ascontiguousarray(out, dtype=np.float32)


@lru_cache(maxsize=1)
def _tile_c128() -> NDArray[np.complex128]:
    return scatterer_tile().view(np.complex128).reshape(-1)


# Cells are counted from far below any patient coordinate so that truncation equals floor.
_OFFSET_CELLS = np.float32(1 << 16)
# Multiplicative hash constants of the block index (x, y, z), and the final mixing multiplier.
_HASH = np.array([73856093, 19349663, 83492791], dtype=np.uint32)
_MIX = np.uint32(0x9E3779B1)
# After ``h >> 17`` the three block offsets (bits 27-31, 22-26, 17-21 of h) sit exactly where
# the x, y and z cell indices sit in the flat tile index (bits 10-14, 5-9, 0-4).
_HASH_SHIFT = 3 * TILE_BITS + 2
_FIELD_SHIFT = np.array([2 * TILE_BITS, TILE_BITS, 0], dtype=np.uint32)
_FIELD_MASK = np.array([_MASK << 2 * TILE_BITS, _MASK << TILE_BITS, _MASK], dtype=np.uint32)


def _seed_hash(seed: int) -> np.uint32:
    return np.uint32((int(seed) * 2654435761) & 0xFFFFFFFF)


def tile_index_stacked(p: NDArray[np.float32], seed: int,
                       out: NDArray[np.intp] | None = None,
                       scratch: tuple[NDArray[np.float32], NDArray[np.uint32]] | None = None
                       ) -> NDArray[np.intp]:
    """Flat tile rows ``[...]`` of points given as stacked S coordinates ``p [3, ...]`` (m).

    Same values as ``tile_index(p[0], p[1], p[2], seed)``: the block hash's three offsets are
    added to the cell indices in their final bit positions. ``out`` (intp, ``p.shape[1:]``) and
    ``scratch`` (float32 and uint32 arrays of ``p``'s shape) are optional preallocated buffers.
    """
    shape = (3,) + (1,) * (p.ndim - 1)
    if scratch is None:
        scratch = (np.empty(p.shape, dtype=np.float32), np.empty(p.shape, dtype=np.uint32))
    f, c = scratch
    np.multiply(p, np.float32(1.0 / CELL_M), out=f)
    f += _OFFSET_CELLS
    # Truncation (= floor: the cells are positive and below 2**31, so the int32 conversion, which
    # has a vector instruction, gives the same bits as a uint32 one).
    np.copyto(c.view(np.int32), f, casting="unsafe")
    b = f.view(np.uint32)
    np.right_shift(c, TILE_BITS, out=b)
    b *= _HASH.reshape(shape)
    h = b[0]
    h ^= b[1]
    h ^= b[2]
    h ^= _seed_hash(seed)
    h *= _MIX
    h >>= _HASH_SHIFT
    c <<= _FIELD_SHIFT.reshape(shape)
    c += h
    c &= _FIELD_MASK.reshape(shape)
    # The three parts occupy disjoint bits: their sum is their bitwise or.
    c[0] |= c[1]
    c[0] |= c[2]
    if out is None:
        return c[0].astype(np.intp)
    np.copyto(out, c[0])
    return out


def tile_index(x: NDArray, y: NDArray, z: NDArray, seed: int) -> NDArray[np.intp]:
    """Flat tile row of points with S coordinates ``x, y, z`` (m, same shapes) for ``seed``.

    The cell ``(ix, iy, iz) = floor(p / CELL_M)`` lies in block ``(ix, iy, iz) >> TILE_BITS``; the
    block's hash ``h = ((bx A) ^ (by B) ^ (bz C) ^ hash(seed)) * M`` (uint32) shifts the cell
    within the tile by ``(h >> 27, h >> 22, h >> 17)`` modulo ``TILE`` on each axis.
    """
    p = np.stack([np.asarray(a, dtype=np.float32) for a in (x, y, z)])
    return tile_index_stacked(p, seed)


def sample_field(x: NDArray, y: NDArray, z: NDArray, seed: int) -> NDArray[np.float32]:
    """Field values at points (S coordinates, m): ``[..., 4]`` = (re, im, texture, 0)."""
    idx = tile_index(x, y, z, seed)
    return np.take(_tile_c128(), idx).view(np.float32).reshape(idx.shape + (4,))


