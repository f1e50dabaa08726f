"""Per-volunteer patient model near the left-flank scan site, in the scan frame S.

Frame S (DESIGN.md): origin on the skin at the scan site, ``+z`` into the body along the inward
surface normal, ``+x`` cranial, ``+y = z × x`` posterior (dorsal). Lengths are metres.

Geometry is analytic:

* The torso surface near the site is a cylinder of radius ``torso_radius_m`` with its axis along
  ``x`` at ``(y, z) = (0, R)``; the depth of a point below the skin is
  ``d = R - sqrt(y² + (R-z)²)``.
* The abdominal wall is a stack of layers parallel to the skin (constant ``d`` bands): skin,
  subcutaneous fat (thickness grows with BMI) split by the superficial fascia, and three muscle
  layers (external oblique, internal oblique, transversus abdominis) separated by fasciae.
* Below the wall: a thin extraperitoneal fat layer, then ``VISCERA``; organs are ellipsoids: the
  perirenal fat around the left kidney, the kidney (capsule, cortex, medullary pyramids, renal sinus
  fat opening toward the medial hilum), the spleen cranial to it, the psoas behind it, and the
  descending colon anterior to it with gas pockets.
* Ribs 11 and 12 (and 10 cranially) are elliptic cylinders in the muscle layers that run obliquely
  (caudal toward anterior) along the body surface.

The compression model (``indentation_m``) is a linear series spring of the wall layers under the
probe: uniform stress ``F / A`` over the contact area ``A``; layer ``i`` of thickness ``h_i`` and
modulus ``E_i`` shortens by ``h_i F / (E_i A)``; the total is ``F h / (E A)`` with
``h = Σ h_i`` and ``E = h / Σ (h_i / E_i)``, clipped at ``max_strain * h``. Tissue below the wall
does not move in S; the probe goes deeper by the indentation, so deep structures come closer to it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.anatomy.tissues import TISSUE_PROPERTIES, Tissue, TissueProperties
from drake_us.cohort import Volunteer, check_volunteer_id, volunteer
from drake_us.geometry import matrix_to_quat, quat_from_axis_angle

FloatArray = NDArray[np.float64]


class AnatomyError(ValueError):
    """Bad input to the patient model (shape, non-finite values, out-of-range parameters)."""


def _rot_x(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def _rot_y(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def _rot_z(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """Ellipsoid: centre in S (m), orientation ``R_SE`` (columns: its axes in S), semi-axes (m)."""

    centre_S: FloatArray
    R_SE: FloatArray
    semi_axes_m: FloatArray

    def local(self, p_S: NDArray) -> NDArray:
        """Points ``(..., 3)`` in S expressed in the ellipsoid's axes, divided by the semi-axes."""
        M = (self.R_SE / self.semi_axes_m[None, :]).astype(p_S.dtype)
        return (p_S - self.centre_S.astype(p_S.dtype)) @ M

    def radius2(self, p_S: NDArray) -> NDArray:
        """Squared normalised radius: < 1 inside, 1 on the surface."""
        u = self.local(p_S)
        return np.einsum("...i,...i->...", u, u)


@dataclass(frozen=True)
class Layer:
    """One wall layer below the skin (parallel to it): tissue label and thickness (m)."""

    tissue: Tissue
    thickness_m: float


@dataclass(frozen=True)
class Rib:
    """An elliptic-cylinder rib following the body surface.

    In surface coordinates (``x`` cranial, ``s`` arc length around the torso toward posterior,
    ``d`` depth below the skin) its axis is ``x = x0 + s * tan(angle)``, ``d = depth``; its cross
    section has half-height ``half_width_m`` along x and half-thickness ``half_depth_m`` along d.
    """

    x0_m: float
    depth_m: float
    half_width_m: float
    half_depth_m: float
    angle_rad: float


@dataclass(frozen=True, eq=False)
class Kidney:
    """The left kidney: outer ellipsoid and internal structure.

    The kidney frame K has ``x_K`` along the long axis (upper pole at +x_K), ``z_K`` along its
    width pointing medially (away from the flank, toward the hilum) and ``y_K`` antero-posterior.
    All parts are ellipsoids in S: inside ``outer`` is capsule, inside ``capsule_inner`` (semi-axes
    reduced by the capsule thickness) cortex, inside a pyramid medulla, inside ``sinus`` renal
    sinus (in that order of precedence). The pyramids lie within the cortex-inner ellipsoid (semi-
    axes reduced by ``cortex_thickness_m``), so cortex also forms the columns between them.
    """

    outer: Ellipsoid
    capsule_inner: Ellipsoid
    capsule_thickness_m: float
    cortex_thickness_m: float
    sinus: Ellipsoid
    pyramids: tuple[Ellipsoid, ...]

    @property
    def centre_S(self) -> FloatArray:
        return self.outer.centre_S

    @property
    def length_m(self) -> float:
        return 2.0 * float(self.outer.semi_axes_m[0])


@dataclass(frozen=True, eq=False)
class Patient:
    """A patient model in the scan frame S. Build one with ``make_patient``.

    Attributes:
        volunteer: the cohort row it was built from (None for a phantom).
        seed: random seed of the per-volunteer variation.
        torso_radius_m: radius of curvature of the body surface around the cranio-caudal axis.
        layers: the abdominal-wall layers from the skin down (also the compliant stack).
        pararenal_fat_m: thickness of the extraperitoneal fat layer below the wall.
        deep_tissue: label of the tissue below the wall where no organ is.
        kidney, perirenal, spleen, psoas, colon, gas, ribs: organs (None / empty when absent).
        contact_area_m2: load-bearing area of the probe face on the skin (m^2).
        max_strain: cap on the mean compressive strain of the compliant stack.
        properties: tissue property table used for this patient.
    """

    volunteer: Volunteer | None
    seed: int
    torso_radius_m: float
    layers: tuple[Layer, ...]
    pararenal_fat_m: float
    deep_tissue: Tissue
    kidney: Kidney | None
    perirenal: Ellipsoid | None
    spleen: Ellipsoid | None
    psoas: Ellipsoid | None
    colon: Ellipsoid | None
    gas: tuple[Ellipsoid, ...]
    ribs: tuple[Rib, ...]
    contact_area_m2: float = 1.3e-3
    max_strain: float = 0.6
    properties: dict[Tissue, TissueProperties] = field(
        default_factory=lambda: dict(TISSUE_PROPERTIES), compare=False, repr=False)

    # ------------------------------------------------------------------ compression model

    @property
    def layer_boundaries_m(self) -> FloatArray:
        """Depths below the skin of the layer boundaries ``[0, b1, ..., bn]`` (m)."""
        return np.concatenate([[0.0], np.cumsum([lay.thickness_m for lay in self.layers])])

    @property
    def compliant_thickness_m(self) -> float:
        """h: total thickness of the compressible superficial layers (m)."""
        return float(sum(lay.thickness_m for lay in self.layers))

    @property
    def wall_thickness_m(self) -> float:
        """Depth of the inner surface of the abdominal wall below the skin (m)."""
        return self.compliant_thickness_m

    @property
    def layer_compliance_m_per_pa(self) -> FloatArray:
        """``h_i / E_i`` for each wall layer (m/Pa)."""
        return np.array([lay.thickness_m / self.properties[lay.tissue].youngs_modulus_pa
                         for lay in self.layers])

    @property
    def effective_modulus_pa(self) -> float:
        """E: series modulus of the compliant stack, ``h / Σ (h_i / E_i)`` (Pa)."""
        return self.compliant_thickness_m / float(np.sum(self.layer_compliance_m_per_pa))

    @property
    def contact_stiffness_n_per_m(self) -> float:
        """Linear contact stiffness ``E A / h`` (N/m) below the strain cap."""
        return self.effective_modulus_pa * self.contact_area_m2 / self.compliant_thickness_m

    @property
    def max_indentation_m(self) -> float:
        return self.max_strain * self.compliant_thickness_m

    def indentation_m(self, force_N: ArrayLike) -> FloatArray | float:
        """Surface indentation under the probe for normal force(s) ``force_N`` (N), in m.

        ``F h / (E A)`` for ``F >= 0`` (negative forces, i.e. pulling, give 0), clipped at
        ``max_strain * h``. Vectorised over any shape; returns a float for a scalar.
        """
        f = np.asarray(force_N, dtype=np.float64)
        if not np.all(np.isfinite(f)):
            raise AnatomyError(f"indentation_m: force_N must be finite, got {force_N!r}")
        delta = np.clip(f, 0.0, None) / self.contact_stiffness_n_per_m
        delta = np.minimum(delta, self.max_indentation_m)
        return float(delta) if delta.ndim == 0 else delta

    def contact_parameters(self) -> dict[str, float]:
        """The compression law's parameters, for a compliant-contact model of the patient (SI).

        ``indentation = force * compliant_thickness_m / (effective_modulus_pa * contact_area_m2)``
        up to ``max_strain * compliant_thickness_m``. A hydroelastic patient body whose compliant
        layer has thickness ``h`` and hydroelastic modulus ``E`` under a probe face of area ``A``
        gives the same linear law (pressure = E * penetration / h).
        """
        return {
            "compliant_thickness_m": self.compliant_thickness_m,
            "effective_modulus_pa": self.effective_modulus_pa,
            "contact_area_m2": self.contact_area_m2,
            "contact_stiffness_n_per_m": self.contact_stiffness_n_per_m,
            "max_strain": self.max_strain,
            "max_indentation_m": self.max_indentation_m,
        }

    def force_for_indentation_N(self, indentation_m: ArrayLike) -> FloatArray | float:
        """Inverse of ``indentation_m`` below the strain cap (N)."""
        d = np.asarray(indentation_m, dtype=np.float64)
        f = np.clip(d, 0.0, self.max_indentation_m) * self.contact_stiffness_n_per_m
        return float(f) if f.ndim == 0 else f

    def compressed_boundaries_m(self, indentation_m: float) -> tuple[FloatArray, FloatArray]:
        """Layer boundaries before and after compressing the stack by ``indentation_m``.

        Returns ``(b_ref, b_def)``: reference depths below the undeformed skin and the depths the
        same material boundaries have when the skin is pushed in by ``indentation_m`` under uniform
        stress (each layer shortens in proportion to its compliance; the wall's inner surface does
        not move).
        """
        b = self.layer_boundaries_m
        c = np.concatenate([[0.0], np.cumsum(self.layer_compliance_m_per_pa)])
        u = indentation_m * (1.0 - c / c[-1])
        return b, b + u

    # ------------------------------------------------------------------ geometry

    def depth_below_skin_m(self, p_S: ArrayLike) -> NDArray:
        """Depth ``d`` (m) of points ``(..., 3)`` in S below the undeformed skin (< 0 outside)."""
        p = np.asarray(p_S)
        R = self.torso_radius_m
        return R - np.sqrt(p[..., 1] ** 2 + (R - p[..., 2]) ** 2)

    def skin_point_S(self, x_m: float, y_m: float) -> FloatArray:
        """The point on the undeformed skin at cranial coordinate x and lateral coordinate y (m)."""
        R = self.torso_radius_m
        if abs(y_m) >= R:
            raise AnatomyError(f"skin_point_S: |y|={abs(y_m)} m is beyond the torso radius {R} m")
        return np.array([x_m, y_m, R - np.sqrt(R * R - y_m * y_m)])

    def skin_normal_pose(self, x_m: float, y_m: float) -> tuple[FloatArray, FloatArray]:
        """Probe pose ``(q_SP, p_SP)`` standing on the skin at (x, y), beam along the inward normal.

        The array (P x) stays along S x (cranial); at (0, 0) this is ``target_pose()``. For
        sliding the probe around the curved flank.
        """

        p = self.skin_point_S(x_m, y_m)
        # The inward normal at (y, z) points to the torso axis: a rotation about S x.
        angle = np.arctan2(y_m, self.torso_radius_m - p[2])
        return quat_from_axis_angle([1.0, 0.0, 0.0], angle), p

    @property
    def kidney_centre_S(self) -> FloatArray:
        """Centre of the kidney in S (m), uncompressed."""
        if self.kidney is None:
            raise AnatomyError("this patient model has no kidney")
        return self.kidney.centre_S.copy()

    @property
    def kidney_depth_m(self) -> float:
        """Depth of the kidney centre below the skin (m), uncompressed."""
        return float(self.depth_below_skin_m(self.kidney_centre_S))

    def kidney_surface_depth_m(self) -> float:
        """Depth below the skin of the kidney's shallowest point on the S z-axis line (m)."""
        k = self.kidney
        if k is None:
            raise AnatomyError("this patient model has no kidney")
        z = np.linspace(0.0, 0.25, 5001)
        pts = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=-1)
        inside = np.flatnonzero(k.outer.radius2(pts) <= 1.0)
        if inside.size == 0:
            raise AnatomyError("the kidney does not cross the S z axis")
        return float(z[inside[0]])

    def target_pose(self) -> tuple[FloatArray, FloatArray]:
        """The nominal probe pose ``(q_SP, p_SP)``: vertical on the scan site (P aligned with S).

        The kidney is visible in this view by construction of ``make_patient``.
        """
        return np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)

    def kidney_long_axis_pose(self) -> tuple[FloatArray, FloatArray]:
        """A probe pose ``(q_SP, p_SP)`` whose image plane contains the kidney's long axis.

        The probe stands on the skin point above the kidney centre, beam axis along S z, image
        lateral axis along the long axis projected into the skin tangent plane, then tilted about
        its elevation axis so the beam plane contains the long axis (a sonographer's goal view).
        """

        c = self.kidney_centre_S
        ax = self.kidney.outer.R_SE[:, 0]  # type: ignore[union-attr]
        if ax[0] < 0:
            ax = -ax
        p = self.skin_point_S(float(c[0]), float(c[1]))
        # Beam plane spanned by the long axis and the line from p to the centre.
        to_c = c - p
        z_P = to_c / np.linalg.norm(to_c)
        x_P = ax - np.dot(ax, z_P) * z_P
        x_P /= np.linalg.norm(x_P)
        y_P = np.cross(z_P, x_P)
        R_SP = np.stack([x_P, y_P, z_P], axis=1)
        return matrix_to_quat(R_SP), p

    # ------------------------------------------------------------------ classification

    def classify(self, p_S: ArrayLike) -> NDArray[np.uint8]:
        """Tissue label (``Tissue`` values, uint8) of points ``(..., 3)`` in S (undeformed, m).

        Points above the skin are ``GEL``. Vectorised; float32 or float64 input.
        """
        p = np.asarray(p_S)
        if p.ndim == 0 or p.shape[-1] != 3:
            raise AnatomyError(f"classify: expected points of shape (..., 3), got {p.shape}")
        if p.dtype not in (np.float32, np.float64):
            p = p.astype(np.float64)
        shape = p.shape[:-1]
        flat = p.reshape(-1, 3)
        R = p.dtype.type(self.torso_radius_m)
        rho = np.sqrt(flat[:, 1] ** 2 + (R - flat[:, 2]) ** 2)
        d = R - rho
        return self._classify_flat(flat, d, rho).reshape(shape)

    def _layer_lut(self) -> tuple[FloatArray, NDArray[np.uint8]]:
        b = self.layer_boundaries_m
        edges = np.concatenate([b, [b[-1] + self.pararenal_fat_m]])
        lut = np.array([Tissue.GEL] + [lay.tissue for lay in self.layers]
                       + [Tissue.PERIRENAL_FAT, self.deep_tissue], dtype=np.uint8)
        return edges, lut

    def _classify_flat(self, p: NDArray, d: NDArray, rho: NDArray) -> NDArray[np.uint8]:
        """Labels of flat points ``p [N,3]`` (S, undeformed) with precomputed depth ``d``."""
        edges, lut = self._layer_lut()
        labels = lut[np.searchsorted(edges.astype(d.dtype), d, side="right")]
        wall = self.wall_thickness_m
        deep_idx = np.flatnonzero(d >= wall)
        if deep_idx.size:
            q = p[deep_idx]
            sub = labels[deep_idx]
            for ell, tissue in self.organs():
                sub[ell.radius2(q) <= 1.0] = tissue
            if self.kidney is not None:
                self._classify_kidney(q, sub)
            labels[deep_idx] = sub
        if self.ribs:
            rib_lo = min(r.depth_m - r.half_depth_m for r in self.ribs)
            rib_hi = max(r.depth_m + r.half_depth_m for r in self.ribs)
            idx = np.flatnonzero((d >= rib_lo) & (d <= rib_hi))
            if idx.size:
                R = self.torso_radius_m
                q = p[idx]
                s = R * np.arctan2(q[:, 1], R - q[:, 2])
                x = q[:, 0]
                dd = d[idx]
                hit = np.zeros(idx.size, dtype=bool)
                for r in self.ribs:
                    ex = (x - r.x0_m - s * np.tan(r.angle_rad)) * np.cos(r.angle_rad)
                    ed = (dd - r.depth_m) / r.half_depth_m
                    hit |= (ex / r.half_width_m) ** 2 + ed * ed <= 1
                labels[idx[hit]] = Tissue.RIB
        return labels

    def organs(self) -> list[tuple[Ellipsoid, Tissue]]:
        """Organ ellipsoids below the wall in painting order (later ones win), kidney excluded."""
        out: list[tuple[Ellipsoid, Tissue]] = []
        for ell, tissue in ((self.perirenal, Tissue.PERIRENAL_FAT), (self.psoas, Tissue.MUSCLE),
                            (self.colon, Tissue.BOWEL), (self.spleen, Tissue.SPLEEN)):
            if ell is not None:
                out.append((ell, tissue))
        out += [(g, Tissue.BOWEL_GAS) for g in self.gas]
        return out

    def _classify_kidney(self, q: NDArray, sub: NDArray[np.uint8]) -> None:
        k = self.kidney
        assert k is not None
        inside = np.flatnonzero(k.outer.radius2(q) <= 1.0)
        if inside.size == 0:
            return
        qi = q[inside]
        lab = np.full(inside.size, Tissue.KIDNEY_CAPSULE, dtype=np.uint8)
        lab[k.capsule_inner.radius2(qi) <= 1.0] = Tissue.KIDNEY_CORTEX
        med = np.zeros(inside.size, dtype=bool)
        for pyr in k.pyramids:
            med |= pyr.radius2(qi) <= 1.0
        lab[med] = Tissue.KIDNEY_MEDULLA
        lab[k.sinus.radius2(qi) <= 1.0] = Tissue.RENAL_SINUS
        sub[inside] = lab


# ---------------------------------------------------------------------------- construction


def _z_extent(R: FloatArray, semi: FloatArray) -> float:
    """Half extent along S z of an ellipsoid with axes ``R`` (columns) and semi-axes ``semi``."""
    return float(np.sqrt(np.sum((R[2, :] * semi) ** 2)))


def _centre_z(torso_r: float, y: float, min_depth: float, z_extent: float) -> float:
    """Centre z of an ellipsoid at lateral y whose top is ``min_depth`` below the curved skin.

    Conservative: the skin depth is measured along z at the centre's y, and the curved layers lie
    shallower than that elsewhere.
    """
    skin_z = torso_r - np.sqrt(torso_r**2 - y**2)
    return float(skin_z + min_depth + z_extent + 0.002 * abs(y) / 0.01)


def default_seed(volunteer_id: int) -> int:
    """The deterministic per-volunteer seed used when ``make_patient`` gets ``seed=None``."""
    return 7919 * check_volunteer_id(volunteer_id) + 104729


def _pyramids(centre: FloatArray, R_SK: FloatArray, a: float, b: float, c: float,
              cortex: float, rng: np.random.Generator) -> tuple[Ellipsoid, ...]:
    """Medullary pyramids around the sinus: base at the cortex-medulla junction, apex inward.

    Semi-axes ``a`` (long axis x_K), ``c`` (y_K), ``b`` (z_K, toward the hilum); ``cortex`` is the
    cortical thickness. Each pyramid is an ellipsoid elongated toward the sinus, placed so it stays
    inside the cortex-inner ellipsoid.
    """
    out = []
    ai, ci, bi = a - cortex, c - cortex, b - cortex
    # Rows: in the coronal mid-plane (y_K = 0) and one anterior and one posterior row.
    for y_frac, n, phase in ((0.0, 8, 0.0), (0.45, 5, 0.3), (-0.45, 5, 0.6)):
        for k in range(n):
            phi = phase + 2 * np.pi * (k + 0.5) / n + rng.normal(0.0, 0.12)
            dx, dz = np.cos(phi), np.sin(phi)
            if dz > 0.75:
                continue  # the hilum (medial side) has no pyramid
            semi = np.array([0.0068, 0.0056, 0.0050]) * (1.0 + rng.normal(0.0, 0.08, 3))
            yk = y_frac * ci
            # Point on the cortex-inner ellipsoid in this direction, then inward by the radial semi.
            shrink = np.sqrt(max(1.0 - (yk / ci) ** 2, 0.05))
            base = np.array([ai * shrink * dx, yk, bi * shrink * dz])
            radial = np.array([dx / ai, 0.0, dz / bi])  # surface normal direction (x-z)
            radial /= np.linalg.norm(radial)
            ck = base - radial * (semi[0] + 0.0005)
            tang = np.cross([0.0, 1.0, 0.0], radial)
            R_KY = np.stack([radial, tang, [0.0, 1.0, 0.0]], axis=1)
            out.append(Ellipsoid(centre + R_SK @ ck, R_SK @ R_KY, semi))
    return tuple(out)


def make_patient(volunteer_id: int, seed: int | None = None) -> Patient:
    """The patient model of volunteer ``volunteer_id`` (1..24).

    Driven by the cohort row (BMI sets subcutaneous and perirenal fat, sex and weight the muscle,
    height the kidney size and torso curvature) plus per-volunteer random variation from ``seed``
    (default ``default_seed(volunteer_id)``, so the result is deterministic). The kidney lies under
    the scan site so that it is visible in the nominal (vertical) view.
    """
    vol = volunteer(volunteer_id)
    if seed is None:
        seed = default_seed(vol.id)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise AnatomyError(f"make_patient: seed must be an int, got {seed!r}")
    rng = np.random.default_rng(int(seed))
    male = vol.gender == "male"
    bmi = vol.bmi
    mm = 1e-3

    def lognorm(sigma: float) -> float:
        return float(np.exp(rng.normal(0.0, sigma)))

    skin = (1.8 + (0.2 if male else 0.0)) * mm * lognorm(0.08)
    fat = (3.5 + 1.5 * (bmi - 16.0)) * mm * (1.0 if male else 1.25) * lognorm(0.12)
    fat = max(fat, 2.5 * mm)
    muscle_scale = (1.15 if male else 0.9) * (vol.weight_kg / 60.0) ** 0.3
    eo, io, ta = (np.array([5.5, 7.0, 4.0]) * mm * muscle_scale
                  * np.exp(rng.normal(0.0, 0.1, 3)))
    fas = 1.0 * mm * lognorm(0.1)
    layers: list[Layer] = [Layer(Tissue.SKIN, skin)]
    if fat > 8 * mm:  # the superficial (Scarpa's) fascia splits thicker fat
        f1 = fat * (0.4 + 0.1 * rng.random())
        layers += [Layer(Tissue.FAT, f1), Layer(Tissue.FASCIA, 0.7 * mm),
                   Layer(Tissue.FAT, fat - f1)]
    else:
        layers.append(Layer(Tissue.FAT, fat))
    layers += [Layer(Tissue.FASCIA, fas), Layer(Tissue.MUSCLE, eo), Layer(Tissue.FASCIA, 0.8 * fas),
               Layer(Tissue.MUSCLE, io), Layer(Tissue.FASCIA, 0.8 * fas), Layer(Tissue.MUSCLE, ta),
               Layer(Tissue.FASCIA, fas)]
    wall = float(sum(lay.thickness_m for lay in layers))
    pararenal = (2.0 + 0.4 * max(bmi - 16.0, 0.0)) * mm * lognorm(0.15)
    torso_r = (0.10 + 0.005 * (bmi - 16.0) + (0.012 if male else 0.0)) * lognorm(0.05)

    # Kidney: realistic size (length ~10-12 cm), depth below the wall, tilt.
    length = 0.108 * (vol.height_m / 1.70) * (1.0 if male else 0.97) * lognorm(0.05)
    length = float(np.clip(length, 0.092, 0.128))  # adult range about 9-13 cm
    width = 0.054 * lognorm(0.07)
    thick = 0.040 * lognorm(0.07)
    a, b, c = length / 2, width / 2, thick / 2
    pm = (4.0 + 0.7 * max(bmi - 16.0, 0.0)) * mm * lognorm(0.15)  # perirenal fat margin
    kx = float(np.clip(rng.normal(0.0, 6 * mm), -12 * mm, 12 * mm))
    ky = float(np.clip(rng.normal(0.0, 4 * mm), -8 * mm, 8 * mm))
    pitch = np.radians(rng.normal(-10.0, 6.0))  # upper pole medial (deeper) on average
    yaw = np.radians(rng.normal(0.0, 7.0))
    roll = np.radians(rng.normal(0.0, 8.0))
    R_SK = _rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll)
    peri_semi = np.array([a + 1.6 * pm, c + pm, b + pm])
    # The perirenal fat's shallowest point sits just below the pararenal fat.
    kd = wall + pararenal + _z_extent(R_SK, peri_semi) + abs(rng.normal(0.0, 2.5 * mm)) + 0.5 * mm
    # Place the centre so that its depth below the curved skin is kd.
    centre = np.array([kx, ky, torso_r - np.sqrt((torso_r - kd) ** 2 - ky**2)])
    outer = Ellipsoid(centre, R_SK, np.array([a, c, b]))
    # Frame K: x long axis, y antero-posterior (semi c), z width toward the hilum (semi b).
    # The sinus fat opens to the hilum on the medial (deep) side, giving the bean shape.
    sinus = Ellipsoid(centre + R_SK @ np.array([0.0, 0.0, 0.45 * b]), R_SK,
                      np.array([0.52 * a, 0.42 * c, 0.56 * b]) * lognorm(0.04))
    cap = 1.0 * mm
    cortex = (7.0 + rng.normal(0.0, 0.6)) * mm
    kidney = Kidney(outer, Ellipsoid(centre, R_SK, np.array([a - cap, c - cap, b - cap])),
                    capsule_thickness_m=cap, cortex_thickness_m=cortex,
                    sinus=sinus, pyramids=_pyramids(centre, R_SK, a, b, c, cortex, rng))
    perirenal = Ellipsoid(centre, R_SK, peri_semi)

    spleen_c = np.array([kx + a * np.cos(pitch) + 0.018 + rng.normal(0.0, 5 * mm),
                         0.012 + rng.normal(0.0, 4 * mm), 0.0])
    spleen_semi = np.array([0.050, 0.040, 0.022]) * lognorm(0.08)
    R_spleen = _rot_y(np.radians(rng.normal(20.0, 6.0)))
    spleen_c[2] = _centre_z(torso_r, float(spleen_c[1]), wall + pararenal + 2 * mm,
                            _z_extent(R_spleen, spleen_semi))
    spleen = Ellipsoid(spleen_c, R_spleen, spleen_semi)

    psoas_c = np.array([kx - 0.02, 0.018, kd + b + 0.016])
    psoas = Ellipsoid(psoas_c, _rot_y(np.radians(-8.0)), np.array([0.15, 0.024, 0.018]))

    colon_c = np.array([kx - 0.045 + rng.normal(0.0, 6 * mm), -0.042 + rng.normal(0.0, 5 * mm),
                        0.0])
    colon_semi = np.array([0.09, 0.017, 0.016]) * lognorm(0.08)
    R_colon = _rot_z(np.radians(rng.normal(0.0, 8.0)))
    colon_c[2] = _centre_z(torso_r, float(colon_c[1]), wall + pararenal + 3 * mm,
                           _z_extent(R_colon, colon_semi))
    colon = Ellipsoid(colon_c, R_colon, colon_semi)
    gas = []
    for _ in range(3):
        gc = colon_c + np.array([rng.uniform(-0.06, 0.06), rng.normal(0.0, 3 * mm),
                                 -0.006 + rng.normal(0.0, 2 * mm)])
        gas.append(Ellipsoid(gc, _rot_z(rng.uniform(0, np.pi)),
                             np.array([0.012, 0.008, 0.006]) * lognorm(0.2)))

    muscle_top = skin + fat + fas
    rib_x = 0.040 + rng.normal(0.0, 5 * mm)
    ribs = []
    for k in range(3):
        ribs.append(Rib(x0_m=rib_x + k * (0.025 + rng.normal(0.0, 2 * mm)),
                        depth_m=muscle_top + 0.55 * (eo + io) + 1 * mm,
                        half_width_m=0.0065 * lognorm(0.08),
                        half_depth_m=0.0045 * lognorm(0.08),
                        angle_rad=np.radians(25.0 + rng.normal(0.0, 5.0))))

    return Patient(volunteer=vol, seed=int(seed), torso_radius_m=float(torso_r),
                   layers=tuple(layers), pararenal_fat_m=float(pararenal),
                   deep_tissue=Tissue.VISCERA, kidney=kidney, perirenal=perirenal, spleen=spleen,
                   psoas=psoas, colon=colon, gas=tuple(gas), ribs=tuple(ribs))


def make_phantom(tissue: Tissue = Tissue.VISCERA, compliant_thickness_m: float = 0.03,
                 torso_radius_m: float = 10.0, heterogeneity: float | None = 0.0) -> Patient:
    """A homogeneous phantom of one tissue (no organs, no ribs), nearly flat surface.

    For calibration and tests: speckle statistics and attenuation are measured on it. The compliant
    stack is one layer of ``tissue`` of ``compliant_thickness_m``. ``heterogeneity`` replaces the
    tissue's texture parameter (0: fully developed speckle); None keeps the table value.
    """
    import dataclasses

    tissue = Tissue(tissue)
    if not compliant_thickness_m > 0:
        raise AnatomyError(f"make_phantom: compliant_thickness_m must be > 0, "
                           f"got {compliant_thickness_m}")
    props = dict(TISSUE_PROPERTIES)
    if heterogeneity is not None:
        if not heterogeneity >= 0:
            raise AnatomyError(f"make_phantom: heterogeneity must be >= 0, got {heterogeneity}")
        props[tissue] = dataclasses.replace(props[tissue], heterogeneity=float(heterogeneity))
    return Patient(volunteer=None, seed=0, torso_radius_m=float(torso_radius_m),
                   layers=(Layer(tissue, compliant_thickness_m),), pararenal_fat_m=0.0,
                   deep_tissue=tissue, kidney=None, perirenal=None, spleen=None, psoas=None,
                   colon=None, gas=(), ribs=(), properties=props)
