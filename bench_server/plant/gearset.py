"""Planetary gear train from structure data: Willis constraints, reduced coordinates, gears.

Sign convention (one for the whole plant, after MSL ``SignConventions``): every shaft speed
is positive in the input's forward direction; an external torque on a shaft is positive
when it accelerates the shaft forward.  A shift element ``k`` joins shafts ``a`` and ``b``
(a brake: ``a`` and the housing); its relative speed is ``w_rel = w_a - w_b`` and its friction
torque ``T_k`` acts as ``-T_k`` on ``a`` and ``+T_k`` on ``b``.

Each simple (minus) planetary set obeys the Willis equation

    w_S - i0 w_R - (1 - i0) w_C = 0,    i0 = -z_R / z_S,

and passes torques in the ratio ``T_S : T_R : T_C = 1 : -i0 : -(1 - i0)`` (power-consistent,
lossless).  With ``n`` shafts and ``m`` independent sets the free train keeps ``n - m``
degrees of freedom.  Reduced coordinates ``q`` are the speeds of ``n - m`` chosen shafts
(input and output first); ``w = G q`` with ``G`` from the constraints, the reduced inertia is
``M = G^T J G`` and an element's slip is ``w_rel = g_k^T q`` with ``g_k = G^T b_k``.

Gears are analysed exactly, in rational arithmetic on the tooth counts, so that ratios such
as 6835/1242 come out as fractions and an ill-posed gear is refused with a precise reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from itertools import combinations
from typing import TYPE_CHECKING, Literal

import numpy as np

from bench_server.core.errors import BenchValueError

if TYPE_CHECKING:
    from numpy.typing import NDArray

ElementKind = Literal["clutch", "brake"]
MEMBER_KINDS = ("S", "C", "R")


@dataclass(frozen=True, slots=True)
class PlanetarySet:
    """A simple planetary set; its members are ``S<k>``, ``C<k>``, ``R<k>`` (k from 1)."""

    name: str
    z_sun: int
    z_ring: int


@dataclass(frozen=True, slots=True)
class ElementSpec:
    """A shift element: a clutch joins two shafts, a brake holds one shaft to the housing."""

    name: str
    kind: ElementKind
    shafts: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class GearTrainSpec:
    """Structure data of a gear train (built by ``bench_server.config``).

    :param sets: the planetary sets, in member-index order.
    :param shafts: ``(shaft name, members on it)`` for every shaft.
    :param inertia_kg_m2: lumped inertia per shaft, same order as ``shafts``.
    :param elements: shift elements.
    :param input_shaft: shaft driven by the input machine.
    :param output_shaft: shaft driving the output machine.
    :param gears: ``(gear name, engaged element names)``.
    """

    sets: tuple[PlanetarySet, ...]
    shafts: tuple[tuple[str, tuple[str, ...]], ...]
    inertia_kg_m2: tuple[float, ...]
    elements: tuple[ElementSpec, ...]
    input_shaft: str
    output_shaft: str
    gears: tuple[tuple[str, tuple[str, ...]], ...]


class GearTrainError(BenchValueError):
    """The structure or a gear is ill-posed; the message names the gear and elements.

    :param field: dotted config field at fault (e.g. ``gearset.gears.3``).
    """

    def __init__(self, message: str, field: str = "gearset") -> None:
        super().__init__(message)
        self.field = field


def _rank_and_solve(rows: list[list[Fraction]], n: int) -> tuple[int, list[list[Fraction]]]:
    """Return the rank and a basis of the null space of ``rows`` (exact Gauss-Jordan)."""
    mat = [r[:] for r in rows]
    pivots: list[int] = []
    r = 0
    for c in range(n):
        piv = next((i for i in range(r, len(mat)) if mat[i][c] != 0), None)
        if piv is None:
            continue
        mat[r], mat[piv] = mat[piv], mat[r]
        p = mat[r][c]
        mat[r] = [v / p for v in mat[r]]
        for i in range(len(mat)):
            if i != r and mat[i][c] != 0:
                f = mat[i][c]
                mat[i] = [a - f * b for a, b in zip(mat[i], mat[r], strict=True)]
        pivots.append(c)
        r += 1
        if r == len(mat):
            break
    free = [c for c in range(n) if c not in pivots]
    basis = []
    for fc in free:
        vec = [Fraction(0)] * n
        vec[fc] = Fraction(1)
        for i, pc in enumerate(pivots):
            vec[pc] = -mat[i][fc]
        basis.append(vec)
    return len(pivots), basis


@dataclass(frozen=True, slots=True)
class Gear:
    """A validated gear: its engaged elements, exact ratio, speeds and torque shares."""

    name: str
    elements: tuple[str, ...]
    ratio: Fraction
    shaft_speeds: tuple[Fraction, ...]  # per unit input speed
    torque_shares: dict[str, float]  # element torque per unit input torque (signed)


class GearTrain:
    """Validated gear train with its reduced-coordinate matrices.

    :param spec: structure data.
    :raises GearTrainError: for an inconsistent structure or an ill-posed gear.
    """

    def __init__(self, spec: GearTrainSpec) -> None:
        """Check the structure, build ``G``, ``M`` and the element vectors, analyse gears."""
        self.spec = spec
        self.shaft_names = tuple(name for name, _ in spec.shafts)
        self.element_names = tuple(e.name for e in spec.elements)
        self._index = {name: i for i, name in enumerate(self.shaft_names)}
        self._check_structure()
        self.n_shafts = len(self.shaft_names)
        self.i_in = self._index[spec.input_shaft]
        self.i_out = self._index[spec.output_shaft]
        self._willis = self._willis_rows()
        rank, _ = _rank_and_solve(self._willis, self.n_shafts)
        if rank != len(spec.sets):
            raise GearTrainError("the planetary sets' constraints are not independent")
        self.dof = self.n_shafts - rank
        self.coordinates = self._choose_coordinates()
        self.G = self._g_matrix()
        self.J = np.diag(np.asarray(spec.inertia_kg_m2, dtype=np.float64))
        self.B = np.zeros((len(spec.elements), self.n_shafts))
        for k, el in enumerate(spec.elements):
            self.B[k, self._index[el.shafts[0]]] = 1.0
            if el.kind == "clutch":
                self.B[k, self._index[el.shafts[1]]] = -1.0
        self.g = self.B @ self.G  # (elements x dof): w_rel = g @ q
        self.gears = {name: self._analyse(name, els) for name, els in spec.gears}

    # -- structure -----------------------------------------------------------------------
    def _check_structure(self) -> None:
        spec = self.spec
        members = [f"{k}{i + 1}" for i in range(len(spec.sets)) for k in MEMBER_KINDS]
        seen: dict[str, str] = {}
        for shaft, mems in spec.shafts:
            for m in mems:
                if m not in members:
                    raise GearTrainError(
                        f"shaft {shaft}: unknown member {m!r}", f"gearset.shafts.{shaft}"
                    )
                if m in seen:
                    raise GearTrainError(
                        f"member {m} sits on shafts {seen[m]} and {shaft}",
                        f"gearset.shafts.{shaft}",
                    )
                seen[m] = shaft
        missing = [m for m in members if m not in seen]
        if missing:
            raise GearTrainError(f"members on no shaft: {', '.join(missing)}", "gearset.shafts")
        if len(spec.inertia_kg_m2) != len(spec.shafts):
            raise GearTrainError("one inertia per shaft is needed")
        for name in (spec.input_shaft, spec.output_shaft):
            if name not in self._index:
                raise GearTrainError(f"unknown shaft {name!r}", "gearset")
        if spec.input_shaft == spec.output_shaft:
            raise GearTrainError("input and output must be different shafts")
        for el in spec.elements:
            need = 2 if el.kind == "clutch" else 1
            if len(el.shafts) != need or any(s not in self._index for s in el.shafts):
                raise GearTrainError(
                    f"a {el.kind} needs {need} known shaft(s), got {list(el.shafts)}",
                    f"gearset.elements.{el.name}",
                )
            if el.kind == "clutch" and el.shafts[0] == el.shafts[1]:
                raise GearTrainError(
                    f"joins shaft {el.shafts[0]} to itself", f"gearset.elements.{el.name}"
                )
        self._member_shaft = {m: self._index[s] for m, s in seen.items()}

    def _willis_rows(self) -> list[list[Fraction]]:
        rows = []
        for i, ps in enumerate(self.spec.sets):
            i0 = Fraction(-ps.z_ring, ps.z_sun)
            row = [Fraction(0)] * len(self.shaft_names)
            for kind, coef in (("S", Fraction(1)), ("R", -i0), ("C", -(1 - i0))):
                row[self._member_shaft[f"{kind}{i + 1}"]] += coef
            rows.append(row)
        return rows

    def _choose_coordinates(self) -> tuple[int, ...]:
        """Pick ``dof`` shafts, input and output first, whose speeds fix all others."""
        others = [i for i in range(self.n_shafts) if i not in (self.i_in, self.i_out)]
        for extra in combinations(others, self.dof - 2):
            chosen = (self.i_in, self.i_out, *extra)
            rows = self._willis + [
                [Fraction(int(j == c)) for j in range(self.n_shafts)] for c in chosen
            ]
            rank, _ = _rank_and_solve(rows, self.n_shafts)
            if rank == self.n_shafts:
                return chosen
        raise GearTrainError("input and output speeds are not independent in the free train")

    def _g_matrix(self) -> NDArray[np.float64]:
        g = np.zeros((self.n_shafts, self.dof))
        for col, c in enumerate(self.coordinates):
            rows = self._willis + [
                [Fraction(int(j == k)) for j in range(self.n_shafts)]
                for k in self.coordinates
                if k != c
            ]
            _, basis = _rank_and_solve(rows, self.n_shafts)
            vec = basis[0]
            scale = vec[c]
            g[:, col] = [float(v / scale) for v in vec]
        return g

    # -- gears ---------------------------------------------------------------------------
    def _analyse(self, name: str, els: tuple[str, ...]) -> Gear:
        where = f"gearset.gears.{name}"
        unknown = [e for e in els if e not in self.element_names]
        if unknown:
            raise GearTrainError(f"gear {name}: unknown element(s) {', '.join(unknown)}", where)
        label = f"gear {name} ({' + '.join(els)})"
        rows = self._willis + [
            [Fraction(int(v)) for v in self.B[self.element_names.index(e)]] for e in els
        ]
        rank, basis = _rank_and_solve(rows, self.n_shafts)
        nullity = self.n_shafts - rank
        if nullity == 0:
            raise GearTrainError(f"{label} locks the whole train (over-determined)", where)
        if nullity > 1:
            raise GearTrainError(
                f"{label} is under-determined: it leaves {nullity} degrees of freedom", where
            )
        if rank - len(self.spec.sets) != len(els):
            raise GearTrainError(
                f"{label} is over-determined: its elements are not independent "
                "(one is redundant and its torque undefined)",
                where,
            )
        vec = basis[0]
        w_in, w_out = vec[self.i_in], vec[self.i_out]
        if w_in == 0:
            raise GearTrainError(f"{label} brakes the input shaft", where)
        if w_out == 0:
            raise GearTrainError(f"{label} holds the output shaft (tie-up)", where)
        speeds = tuple(v / w_in for v in vec)
        return Gear(name, els, w_in / w_out, speeds, self._shares(els))

    def _shares(self, els: tuple[str, ...]) -> dict[str, float]:
        """Return the static element torques per unit input torque (lossless, at rest).

        Equilibrium ``G^T (e_in + T_out e_out) - sum_k g_k T_k = 0`` for the unknowns
        ``T_out`` and the element torques ``T_k``.
        """
        idx = [self.element_names.index(e) for e in els]
        gt = self.G.T
        a = np.column_stack([gt[:, self.i_out], *(-self.g[k] for k in idx)])
        rhs = -gt[:, self.i_in]
        sol = np.linalg.lstsq(a, rhs, rcond=None)[0]
        return {e: float(sol[1 + j]) for j, e in enumerate(els)}

    # -- dynamics helpers ----------------------------------------------------------------
    def reduced_inertia(self, extra_kg_m2: dict[str, float] | None = None) -> NDArray[np.float64]:
        """Return ``M = G^T J G`` with optional extra inertia on named shafts (dynos)."""
        j = self.J.copy()
        for shaft, value in (extra_kg_m2 or {}).items():
            j[self._index[shaft], self._index[shaft]] += value
        m: NDArray[np.float64] = self.G.T @ j @ self.G
        return m

    def shaft_index(self, name: str) -> int:
        """Index of a shaft by name."""
        return self._index[name]
