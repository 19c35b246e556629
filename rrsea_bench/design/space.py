"""The design space of the reconfigurable spring element (paper Fig. 4) and its inverse problem.

One design is (configuration, pairs m, offset φ, pre-tension Δl) on the springs of a base
parameter file. The paper's eq. 1-6 are evaluated in closed form over a whole grid of designs
at once (numpy, no loop over designs): working space, peak torque and stiffness of each. Given a
specification, `find` keeps the designs that meet it and ranks them by a stated criterion;
`design_params` turns one into a parameter file that `run` takes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rrsea_bench.config import to_toml
from rrsea_bench.errors import ConfigError
from rrsea_bench.log.folder import save_figure, write_atomic
from rrsea_bench.model.params import ActuatorParams, SpringParams, file_table, load_params

if TYPE_CHECKING:
    from matplotlib.figure import Figure

DEG = math.pi / 180.0
MIN_PRETENSION_M = 0.0005  # the paper's minimum in every configuration: never a slack element
MAX_PAIRS = {1: 6, 2: 6, 3: 4}  # configuration 3 holds up to 4 pairs (paper Fig. 2e)
_COARSE_POINTS = 97    # β samples per design to bracket where K_eq first stops being positive
_BISECTIONS = 30       # then bisection: ~1e-9 of the working space
_CHUNK = 20_000        # designs per block: bounds the (designs × β) temporaries to ~15 MB


@dataclass(frozen=True)
class DesignGrid:
    """Designs as parallel arrays, one entry per design (SI: offsets in rad, lengths in m)."""

    configuration: NDArray[np.int64]
    pairs: NDArray[np.int64]
    offset_rad: NDArray[np.float64]
    pretension_m: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.configuration.size)

    def take(self, index: slice | list[int] | NDArray[np.intp]) -> DesignGrid:
        return DesignGrid(*(np.asarray(a)[index] for a in dataclasses.astuple(self)))


@dataclass(frozen=True)
class DesignTable:
    """What the closed-form model says of each design of a grid (NaN where `valid` is False)."""

    grid: DesignGrid
    valid: NDArray[np.bool_]                 # K_eq > 0 at rest and a working space beyond 0
    working_space_rad: NDArray[np.float64]   # β_max; the element is odd, so the space is ±β_max
    peak_torque_nm: NDArray[np.float64]      # τ_e(β_max)
    stiffness_rest_nm_per_rad: NDArray[np.float64]  # K_eq(0)
    stiffness_max_nm_per_rad: NDArray[np.float64]   # largest K_eq over the working space


def grid(spring: SpringParams, *, configurations: tuple[int, ...] = (1, 2, 3),
         pretension_mm: tuple[float, float, int] | None = None,
         offset_deg: tuple[float, float, int] = (0.0, 30.0, 61),
         pairs: tuple[int, ...] = (1, 2, 3, 4, 5, 6)) -> DesignGrid:
    """Every combination: configuration 1 varies Δl only (φ = 0); 2 and 3 vary φ and Δl, 3 with
    at most 4 pairs. Δl runs from the paper's 0.5 mm minimum to just short of the extension limit."""
    if pretension_mm is None:
        pretension_mm = (MIN_PRETENSION_M * 1e3, 0.98 * spring.max_extension_m * 1e3, 100)
    dl = np.linspace(pretension_mm[0], pretension_mm[1], int(pretension_mm[2])) * 1e-3
    phi = np.radians(np.linspace(offset_deg[0], offset_deg[1], int(offset_deg[2])))
    parts = []
    for conf in configurations:
        if conf not in MAX_PAIRS:
            raise ConfigError(f"--configurations: {conf} is not one of 1, 2, 3")
        m = np.array([p for p in pairs if 1 <= p <= MAX_PAIRS[conf]])
        phis = np.zeros(1) if conf == 1 else phi
        mm, pp, ll = (a.ravel() for a in np.meshgrid(m, phis, dl, indexing="ij"))
        parts.append((np.full(mm.size, conf), mm, pp, ll))
    return DesignGrid(*(np.concatenate([p[i] for p in parts]) for i in range(4)))


def single(spring: SpringParams) -> DesignGrid:
    """The one design a SpringParams describes."""
    return DesignGrid(np.array([spring.configuration]), np.array([spring.pairs]),
                      np.array([0.0 if spring.configuration == 1 else math.radians(spring.offset_deg)]),
                      np.array([spring.pretension_m]))


# -- the closed-form model, vectorised over designs and deflections -------------------------

def _per_spring(spring: SpringParams, r2: NDArray[np.float64], a: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(1 - l0/l)·sin a and dβ of it, for spring angle a (paper eq. 2-6), broadcast."""
    r1, l0 = spring.inner_radius_m, spring.rest_length_m
    length = np.sqrt(r1 * r1 + r2 * r2 - 2.0 * r1 * r2 * np.cos(a))
    s = np.sin(a)
    torque = (1.0 - l0 / length) * s
    stiffness = l0 * r1 * r2 * s * s / length**3 + (1.0 - l0 / length) * np.cos(a)
    return torque, stiffness


def curves(spring: SpringParams, designs: DesignGrid, beta_rad: ArrayLike
           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """τ_e and K_eq of every design at every β: shape (designs, β) for a 1-D β, or designs' own
    β when `beta_rad` has shape (designs, k). The springs of a pair sit at +φ and −φ in
    configurations 2 and 3 (as rrsea_bench.model.params has them), both at 0 in configuration 1."""
    beta = np.asarray(beta_rad, dtype=float)
    if beta.ndim == 1:
        beta = np.broadcast_to(beta, (len(designs), beta.size))
    col = (slice(None), None)
    r2 = (spring.inner_radius_m + spring.rest_length_m + designs.pretension_m)[col]
    phi = np.where(designs.configuration == 1, 0.0, designs.offset_rad)[col]
    t1, k1 = _per_spring(spring, r2, beta + phi)
    t2, k2 = _per_spring(spring, r2, beta - phi)
    gain = (designs.pairs * spring.stiffness_n_per_m * spring.inner_radius_m)[col] * r2
    return gain * (t1 + t2), gain * (k1 + k2)


def evaluate(spring: SpringParams, designs: DesignGrid) -> DesignTable:
    """Working space, peak torque and stiffness of every design, in blocks of _CHUNK designs."""
    blocks = [_evaluate_block(spring, designs.take(slice(i, i + _CHUNK)))
              for i in range(0, max(len(designs), 1), _CHUNK)]
    fields = [np.concatenate([getattr(b, f.name) for b in blocks])
              for f in dataclasses.fields(DesignTable) if f.name != "grid"]
    return DesignTable(designs, *fields)


def _evaluate_block(spring: SpringParams, d: DesignGrid) -> DesignTable:
    r1, l0 = spring.inner_radius_m, spring.rest_length_m
    r2 = r1 + l0 + d.pretension_m
    l_max = l0 + spring.max_extension_m
    cos_a = (r1 * r1 + r2 * r2 - l_max * l_max) / (2.0 * r1 * r2)
    a_max = np.arccos(np.clip(cos_a, -1.0, 1.0))
    phi = np.where(d.configuration == 1, 0.0, d.offset_rad)
    end = np.where(cos_a < 1.0, a_max - phi, 0.0)  # the first spring to reach its limit
    _, k_rest = curves(spring, d, np.zeros(1))
    k_rest = k_rest[:, 0]
    valid = (end > 0.0) & (k_rest > 0.0)
    # As SpringModel: the space ends short of the extension limit where K_eq first stops being
    # positive (a strongly offset element softens). Bracket on a coarse β grid, then bisect.
    frac = np.linspace(0.0, 1.0, _COARSE_POINTS)
    _, k = curves(spring, d, end[:, None] * frac)
    soft = k <= 0.0
    first = np.where(soft.any(axis=1), soft.argmax(axis=1), _COARSE_POINTS)
    ws = end.copy()
    s = np.flatnonzero(valid & (first < _COARSE_POINTS))  # only these need the bisection
    if s.size:
        sub = d.take(s)
        lo, hi = end[s] * frac[first[s] - 1], end[s] * frac[first[s]]
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            positive = curves(spring, sub, mid[:, None])[1][:, 0] > 0.0
            lo, hi = np.where(positive, mid, lo), np.where(positive, hi, mid)
        ws[s] = lo
    ws = np.where(valid, ws, 0.0)
    tau_end, k_end = (c[:, 0] for c in curves(spring, d, ws[:, None]))
    k_max = np.maximum(np.where(end[:, None] * frac <= ws[:, None], k, -np.inf).max(axis=1), k_end)
    nan = np.full(len(d), np.nan)
    return DesignTable(d, valid, np.where(valid, ws, nan), np.where(valid, tau_end, nan),
                       np.where(valid, k_rest, nan), np.where(valid, k_max, nan))


def stiffness_at(spring: SpringParams, designs: DesignGrid, table: DesignTable,
                 deflection_deg: float) -> NDArray[np.float64]:
    """K_eq (N·m/rad) of every design at one deflection; NaN outside its working space."""
    beta = np.full(len(designs), deflection_deg * DEG)
    _, k = curves(spring, designs, beta[:, None])
    return np.where(table.working_space_rad >= abs(deflection_deg) * DEG, k[:, 0], np.nan)


# -- the inverse problem --------------------------------------------------------------------

RANKINGS = {
    "k0": "softest at rest first (lowest K_eq(0): the paper's low impedance for pHRI)",
    "torque": "largest peak torque first",
    "springs": "fewest springs first",
    "fit": "closest to the --stiffness-at targets first (largest relative error)",
}


@dataclass(frozen=True)
class Spec:
    """What a design must meet; None leaves a quantity free. Stiffness in N·m/°, angles in °."""

    k0_max_nm_per_deg: float | None = None
    k0_min_nm_per_deg: float | None = None
    torque_min_nm: float | None = None
    working_space_min_deg: float | None = None
    stiffness_at: tuple[tuple[float, float], ...] = ()  # (deflection °, K_eq N·m/°)
    stiffness_tolerance: float = 0.10                     # relative, for stiffness_at
    pairs_max: int | None = None
    drive_torque_nm: float | None = None  # the drive's peak at the plate: torque_min must fit it too

    def describe(self) -> str:
        parts = []
        if self.k0_max_nm_per_deg is not None:
            parts.append(f"K_eq(0) ≤ {self.k0_max_nm_per_deg:g} N·m/°")
        if self.k0_min_nm_per_deg is not None:
            parts.append(f"K_eq(0) ≥ {self.k0_min_nm_per_deg:g} N·m/°")
        if self.torque_min_nm is not None:
            parts.append(f"peak torque ≥ {self.torque_min_nm:g} N·m")
        if self.working_space_min_deg is not None:
            parts.append(f"working space ≥ ±{self.working_space_min_deg:g}°")
        parts += [f"K_eq({deg:g}°) = {k:g} N·m/° ± {100 * self.stiffness_tolerance:g} %"
                  for deg, k in self.stiffness_at]
        if self.pairs_max is not None:
            parts.append(f"≤ {self.pairs_max} pairs")
        return ", ".join(parts) or "no constraint"


def parse_stiffness_at(text: str) -> tuple[float, float]:
    """'20:1.5' → (20.0, 1.5): K_eq of 1.5 N·m/° at 20° of deflection."""
    try:
        deg, k = (float(v) for v in text.split(":"))
    except ValueError as cause:
        raise ConfigError(f"--stiffness-at: '{text}' is not DEG:NM_PER_DEG (e.g. 20:1.5)") from cause
    if not (math.isfinite(deg) and math.isfinite(k) and k > 0.0):
        raise ConfigError(f"--stiffness-at: '{text}' needs a finite deflection and a stiffness > 0")
    return deg, k


@dataclass(frozen=True)
class Found:
    """The designs that meet a spec, best first, with what each was ranked on."""

    table: DesignTable
    order: NDArray[np.int64]          # indices into table.grid, best first
    fit_error: NDArray[np.float64]    # per design: worst relative --stiffness-at error (0 if none)
    criterion: str


def find(spring: SpringParams, table: DesignTable, spec: Spec, rank: str = "k0") -> Found:
    """The designs of `table` that meet `spec`, ranked by `rank` (one of RANKINGS); ties go to
    fewer springs, then the lower configuration number, then the smaller pre-tension."""
    if rank not in RANKINGS:
        raise ConfigError(f"--rank: '{rank}' is not one of: {', '.join(RANKINGS)}")
    d = table.grid
    k0 = table.stiffness_rest_nm_per_rad * DEG
    ok = table.valid.copy()
    if spec.k0_max_nm_per_deg is not None:
        ok &= k0 <= spec.k0_max_nm_per_deg
    if spec.k0_min_nm_per_deg is not None:
        ok &= k0 >= spec.k0_min_nm_per_deg
    if spec.torque_min_nm is not None:
        ok &= table.peak_torque_nm >= spec.torque_min_nm
        if spec.drive_torque_nm is not None and spec.drive_torque_nm < spec.torque_min_nm:
            ok &= False
    if spec.working_space_min_deg is not None:
        ok &= table.working_space_rad >= spec.working_space_min_deg * DEG
    if spec.pairs_max is not None:
        ok &= d.pairs <= spec.pairs_max
    fit = np.zeros(len(d))
    for deg, target in spec.stiffness_at:
        k = stiffness_at(spring, d, table, deg) * DEG
        err = np.abs(k / target - 1.0)
        ok &= np.nan_to_num(err, nan=np.inf) <= spec.stiffness_tolerance
        fit = np.maximum(fit, np.nan_to_num(err, nan=np.inf))
    idx = np.flatnonzero(ok)
    primary = {"k0": k0, "torque": -table.peak_torque_nm, "springs": d.pairs.astype(float),
               "fit": fit}[rank][idx]
    # np.lexsort sorts by the last key first.
    order = idx[np.lexsort((d.pretension_m[idx], d.configuration[idx], d.pairs[idx], primary))]
    return Found(table, _distinct(d, order), fit, rank)


def _distinct(d: DesignGrid, order: NDArray[np.int64]) -> NDArray[np.int64]:
    """`order` without the designs that repeat an earlier one's springs: configuration 2 at φ = 0
    is configuration 1, and configuration 3 (pairs alternating, as params has it) is 2 with ≤ 4 pairs."""
    phi = np.where(d.configuration == 1, 0.0, d.offset_rad)[order]
    key = np.stack([d.pairs[order], np.round(phi, 9), np.round(d.pretension_m[order], 12)], axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    return order[np.sort(first)]


def design_spring(spring: SpringParams, designs: DesignGrid, i: int) -> SpringParams:
    """Design i on the base file's springs, as SpringParams."""
    conf = int(designs.configuration[i])
    return dataclasses.replace(spring, configuration=conf, pairs=int(designs.pairs[i]),
                               pretension_m=float(designs.pretension_m[i]),
                               offset_deg=0.0 if conf == 1 else float(np.degrees(designs.offset_rad[i])))


def design_params(base: ActuatorParams, designs: DesignGrid, i: int) -> ActuatorParams:
    """The base actuator with spring design i; the base's [calibration] is dropped (it was fitted
    to another spring: carried over, it would be false provenance)."""
    return dataclasses.replace(base, spring=design_spring(base.spring, designs, i), calibration={})


def write_design(path: Path, base: ActuatorParams, designs: DesignGrid, i: int, description: str
                 ) -> ActuatorParams:
    """Write design i as a full parameter file and read it back as `run` would (strictly)."""
    params = design_params(base, designs, i)
    name = path.stem
    path.parent.mkdir(parents=True, exist_ok=True)
    header = "# Written by `rrsea-bench design`: the base file's actuator with this spring design.\n"
    write_atomic(path, header + to_toml(file_table(params, name, description)), "--write")
    return load_params(path)


# -- figures --------------------------------------------------------------------------------

def families_figure(spring: SpringParams, path: Path, pairs: int = 6,
                    pretensions_mm: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0),
                    offsets_deg: tuple[float, ...] = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0)) -> Path:
    """Paper Fig. 4 as curve families: τ_e(β) and K_eq(β) over Δl (configuration 1) and over φ
    (configuration 2), each curve drawn to the end of its working space (the dot)."""
    from matplotlib.figure import Figure  # Agg canvas, no global backend

    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(2, 2)
    rows = [
        ("configuration 1, Δl", "Δl = {:g} mm",
         DesignGrid(np.ones(len(pretensions_mm), int), np.full(len(pretensions_mm), pairs),
                    np.zeros(len(pretensions_mm)), np.array(pretensions_mm) * 1e-3), pretensions_mm),
        ("configuration 2, φ (Δl = 0.5 mm)", "φ = {:g}°",
         DesignGrid(np.full(len(offsets_deg), 2), np.full(len(offsets_deg), pairs),
                    np.radians(offsets_deg), np.full(len(offsets_deg), MIN_PRETENSION_M)), offsets_deg),
    ]
    for (title, label, designs, values), (ax_t, ax_k) in zip(rows, axes, strict=True):
        table = evaluate(spring, designs)
        colours = [f"C{i}" for i in range(len(values))]
        for i, (v, c) in enumerate(zip(values, colours, strict=True)):
            if not table.valid[i]:
                continue
            ws = table.working_space_rad[i]
            beta = np.linspace(-ws, ws, 201)
            tau, k = curves(spring, designs.take([i]), beta)
            ax_t.plot(beta / DEG, tau[0], color=c, label=label.format(v))
            ax_k.plot(beta / DEG, k[0] * DEG, color=c)
            ax_t.plot([ws / DEG], [tau[0, -1]], "o", color=c, ms=4)
            ax_k.plot([ws / DEG], [k[0, -1] * DEG], "o", color=c, ms=4)
        ax_t.set_title(f"τ_e(β): {title}, {pairs} pairs", fontsize=10)
        ax_k.set_title(f"K_eq(β): {title}, {pairs} pairs", fontsize=10)
        ax_t.set_ylabel("torque τ_e (N·m)")
        ax_k.set_ylabel("stiffness K_eq (N·m/°)")
        ax_t.legend(fontsize=8, loc="upper left")
        for ax in (ax_t, ax_k):
            ax.set_xlabel("deflection β (°)")
            ax.grid(alpha=0.3)
    fig.suptitle("Design space of the spring element (paper Fig. 4); dots: end of the working space "
                 f"(spring extension {spring.max_extension_m * 1e3:g} mm)", fontsize=10)
    return _save(fig, path)


def space_figure(table: DesignTable, path: Path, found: Found | None = None, spec: Spec | None = None
                 ) -> Path:
    """Every design: K_eq at rest against peak torque and working space, by configuration; those that
    meet the spec ringed, the best starred."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5))
    axes = fig.subplots(1, 2)
    d, v = table.grid, table.valid
    k0 = table.stiffness_rest_nm_per_rad * DEG
    for ax, x, xlabel in ((axes[0], table.peak_torque_nm, "peak torque τ_e(β_max) (N·m)"),
                          (axes[1], table.working_space_rad / DEG, "working space β_max (°)")):
        for conf, colour in ((1, "tab:blue"), (2, "tab:green"), (3, "tab:orange")):
            sel = v & (d.configuration == conf)
            ax.scatter(x[sel], k0[sel], s=2, color=colour, alpha=0.3, rasterized=True,
                       label=f"configuration {conf}")
        if found is not None and found.order.size:
            ax.scatter(x[found.order], k0[found.order], s=6, facecolors="none", edgecolors="tab:red",
                       lw=0.6, label="meets the spec")
            best = found.order[0]
            ax.plot([x[best]], [k0[best]], "*", color="tab:red", ms=14, mec="k", label="best")
            ax.legend(fontsize=8)
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("K_eq(0) (N·m/°)")
        ax.grid(alpha=0.3, which="both")
    title = f"{int(v.sum())} feasible designs of {len(d)}"
    if spec is not None:
        title += f"; spec: {spec.describe()}"
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    return save_figure(fig, path, "--figures", 110)


@dataclass(frozen=True)
class ConfigurationSummary:
    """The reach of one configuration over a grid: the bounds of Fig. 4's maps."""

    configuration: int
    designs: int
    working_space_max_deg: float
    peak_torque_max_nm: float
    stiffness_rest_min_nm_per_deg: float
    stiffness_max_nm_per_deg: float


def summarize(table: DesignTable) -> list[ConfigurationSummary]:
    rows = []
    d = table.grid
    for conf in sorted(set(d.configuration.tolist())):
        sel = table.valid & (d.configuration == conf)
        if not sel.any():
            continue
        rows.append(ConfigurationSummary(
            conf, int(sel.sum()), float(np.max(table.working_space_rad[sel]) / DEG),
            float(np.max(table.peak_torque_nm[sel])),
            float(np.min(table.stiffness_rest_nm_per_rad[sel]) * DEG),
            float(np.max(table.stiffness_max_nm_per_rad[sel]) * DEG)))
    return rows
