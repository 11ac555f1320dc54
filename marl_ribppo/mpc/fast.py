"""The fast path of the ego's MPC: OSQP called directly on the data cvxpy compiled.

Mapping the parameter values through cvxpy still costs much more than OSQP itself (cvxpy
rebuilds sparse matrices on every solve). By default (``fast=True``) the program is written
and compiled by cvxpy; per solve only the parameter-dependent vectors are recomputed, as an
affine map fixed at construction, and OSQP is called directly:

- At construction the controller takes cvxpy's OSQP data (``Problem.get_problem_data``) at
  the zero vector and at each unit vector (in its allowed sign) of the stacked parameter
  vector ``p`` (speed, previous acceleration, target speed, front gap, front speed, lower
  and upper speed bounds), so that OSQP's ``q``, ``l``, ``u`` are ``base + M p``, one matrix
  product. ``l`` and ``u`` are formed as cvxpy's OSQP interface forms them: ``l = u = b``
  on the equality rows ``A_eq x = b``, ``-inf <= F x <= g`` on the inequality rows.
- It checks that ``P`` and ``A`` do not depend on the parameters (identical at every probe)
  and that the map reproduces cvxpy's vectors at a generic parameter value, and it finds
  the acceleration and speed entries of OSQP's primal vector through cvxpy's own inverse
  map. If any of this fails it warns (``RuntimeWarning``) and keeps solving through cvxpy
  (`LongitudinalMPC.fast` is then ``False``).
- One ``osqp.OSQP`` object, set up at construction with `OSQP_SETTINGS`, is updated and
  solved per step, warm-started as cvxpy does (from the previous solution if that was
  optimal). `LongitudinalMPC.reset` sets up a new one at the same construction-time data,
  so that a reset controller behaves exactly like a new one.

Both paths solve the same QP with the same settings, but not from the same OSQP state (cvxpy
sets OSQP up at the first solve's data), so their accelerations agree to solver tolerance,
and to rounding where polishing succeeds on both. ``fast=False`` solves through cvxpy on
every step (the reference).

This module reaches into two cvxpy internals: ``Problem.get_problem_data(cp.OSQP)`` (the
QP's matrices and the inverse chain that maps a solver result back to the variables) and
``cvxpy.reductions.solvers.qp_solvers.osqp_qpif.OSQP.STATUS_MAP``. A cvxpy release that
changes either makes `DirectQP` raise `FastPathUnavailable`, which `LongitudinalMPC` turns
into a warning and a fallback to solving through cvxpy; the test suite builds `DirectQP`
directly, so such a release fails the suite loudly instead (``pyproject.toml`` bounds cvxpy
to the releases that suite has passed on).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.mpc.params import ACCEPTED_STATUSES, OSQP_SETTINGS

if TYPE_CHECKING:
    import cvxpy as cp

FloatArray = NDArray[np.float64]


class ProgramParts(Protocol):
    """What `DirectQP` compiles: a cvxpy problem, its parameters in their stacking order,
    and the acceleration and speed variables to read from OSQP's solution."""

    @property
    def problem(self) -> cp.Problem: ...
    @property
    def parameters(self) -> tuple[cp.Parameter, ...]: ...
    @property
    def accel(self) -> cp.Variable: ...
    @property
    def speed(self) -> cp.Variable: ...


_COMPILED_FIELDS = ("accel_index", "speed_index", "P", "A", "base", "M", "n", "n_eq", "_lower")
_COMPILED: dict[Hashable, dict[str, Any]] = {}
"""The compiled data of the programs built so far in this process, by the key the
controller passes (its parameters and gap setting): compiling probes cvxpy once per
parameter entry (about 0.15 s), the same for every controller of the same program. The
arrays are only read (each solve builds its own vectors), so controllers share them."""


class FastPathUnavailable(Exception):
    """The program does not have the form the fast path relies on (the reason says why)."""


class DirectQP:
    """The program in OSQP's form, taken from cvxpy once, and the OSQP object solving it.

    OSQP solves ``min 1/2 x' P x + q' x`` subject to ``l <= A x <= u``. ``P`` and ``A`` are
    fixed; ``(q, l, u)`` are affine in the stacked parameter vector ``p``:
    ``[q; b; g] = base + M p``, where cvxpy's QP form has equality rows ``A_eq x = b`` and
    inequality rows ``F x <= g``, so that ``l = [b; -inf]`` and ``u = [b; g]`` (as in cvxpy's
    OSQP interface). `accel_index` and `speed_index` locate the acceleration and speed
    variables in OSQP's primal vector.

    Raises `FastPathUnavailable` at construction if any of this does not hold.
    """

    def __init__(
        self,
        program: Callable[[], ProgramParts],
        p_setup: FloatArray,
        cache_key: Hashable | None = None,
    ) -> None:
        """``program`` gives the cvxpy program to compile (problem, stacked parameters,
        acceleration and speed variables); it is called only when ``cache_key`` is None
        or names no program compiled before in this process."""
        import cvxpy as cp

        try:
            import osqp
            from cvxpy.reductions.solvers.qp_solvers.osqp_qpif import OSQP as CvxOSQP
        except ImportError as exc:
            raise FastPathUnavailable(f"cannot import OSQP: {exc}") from exc
        if int(str(osqp.__version__).split(".")[0]) < 1:
            raise FastPathUnavailable(f"needs OSQP >= 1, found {osqp.__version__}")
        self._osqp = osqp
        self._solver_error = cp.error.SolverError
        self._status_map: dict[int, str] = {int(k): str(v) for k, v in CvxOSQP.STATUS_MAP.items()}
        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        try:
            compiled = _COMPILED.get(cache_key) if cache_key is not None else None
            if compiled is None:
                parts = program()
                self._compile(parts.problem, parts.parameters, parts.accel, parts.speed)
                if cache_key is not None:
                    _COMPILED[cache_key] = {name: getattr(self, name) for name in _COMPILED_FIELDS}
            else:
                for name, value in compiled.items():
                    setattr(self, name, value)
        except (
            AttributeError,
            IndexError,
            KeyError,
            TypeError,
            ValueError,
            cp.error.SolverError,
        ) as exc:
            raise FastPathUnavailable(f"{type(exc).__name__}: {exc}") from exc
        self.solver: osqp.OSQP | None = None
        self._warm: tuple[FloatArray, FloatArray] | None = None
        try:
            self.setup(p_setup)
        except cp.error.SolverError as exc:
            raise FastPathUnavailable(f"OSQP setup failed: {exc}") from exc

    def _compile(
        self,
        problem: cp.Problem,
        parameters: tuple[cp.Parameter, ...],
        accel: cp.Variable,
        speed: cp.Variable,
    ) -> None:
        import cvxpy as cp
        import cvxpy.settings as s
        import scipy.sparse as sp

        if {x.id for x in problem.parameters()} != {x.id for x in parameters}:
            raise FastPathUnavailable("the problem's parameters are not the stacked ones")
        # Probe each entry in its allowed sign (the speed lower bound is nonpos).
        signs = np.concatenate(
            [
                np.full(prm.size, -1.0 if prm.is_nonpos() and not prm.is_nonneg() else 1.0)
                for prm in parameters
            ]
        )
        n_p = signs.size

        def compile_at(values: FloatArray) -> tuple[Any, Any, FloatArray, dict[str, Any]]:
            assign_parameters(parameters, values)
            data, chain, inverse = problem.get_problem_data(cp.OSQP)
            matrix_a = sp.vstack([data[s.A], data[s.F]], format="csc")
            vectors = np.concatenate([data[s.Q], data[s.B], data[s.G]]).astype(np.float64)
            extra = {"chain": chain, "inverse": inverse, "n_eq": data[s.A].shape[0]}
            return sp.csc_matrix(data[s.P]), matrix_a, vectors, extra

        matrix_p, matrix_a, base, extra = compile_at(np.zeros(n_p))

        def check_matrices(other_p: Any, other_a: Any, where: str) -> None:
            if not (_same_matrix(other_p, matrix_p) and _same_matrix(other_a, matrix_a)):
                raise FastPathUnavailable(f"P or A depends on the parameters ({where})")

        columns = np.empty((base.size, n_p))
        for j in range(n_p):
            unit = np.zeros(n_p)
            unit[j] = signs[j]
            probe_p, probe_a, vectors, _ = compile_at(unit)
            check_matrices(probe_p, probe_a, f"entry {j}")
            columns[:, j] = (vectors - base) * signs[j]
        # The map must reproduce cvxpy's vectors at a generic point (affinity).
        generic = signs * np.random.default_rng(0).uniform(0.5, 2.0, n_p)
        probe_p, probe_a, vectors, _ = compile_at(generic)
        check_matrices(probe_p, probe_a, "generic point")
        if not np.allclose(base + columns @ generic, vectors, rtol=1e-9, atol=1e-9):
            raise FastPathUnavailable("q, l, u are not affine in the parameters")

        n, m = matrix_p.shape[0], matrix_a.shape[0]
        if matrix_p.shape != (n, n) or matrix_a.shape[1] != n or base.size != n + m:
            raise FastPathUnavailable("unexpected shapes of the QP data")
        self.accel_index = self._locate(extra, accel, n, m)
        self.speed_index = self._locate(extra, speed, n, m)
        # OSQP takes scipy csc_matrix (not csc_array) with compact indices, as cvxpy passes.
        self.P = sp.csc_matrix((matrix_p.data, matrix_p.indices, matrix_p.indptr), shape=(n, n))
        self.A = sp.csc_matrix((matrix_a.data, matrix_a.indices, matrix_a.indptr), shape=(m, n))
        self.base = base
        self.M = columns
        self.n = n
        self.n_eq = int(extra["n_eq"])
        self._lower = np.full(m, -np.inf)

    def _locate(
        self, extra: dict[str, Any], variable: cp.Variable, n: int, m: int
    ) -> NDArray[np.intp]:
        """Entries of OSQP's primal vector holding ``variable``, through cvxpy's own inverse map.

        A primal vector ``0, 1, .., n - 1`` is mapped back as if OSQP had returned it; each
        entry of the variable must come back as one distinct integer.
        """
        from types import SimpleNamespace

        raw = SimpleNamespace(
            x=np.arange(n, dtype=np.float64),
            y=np.zeros(m),
            prim_inf_cert=None,
            dual_inf_cert=None,
            info=SimpleNamespace(status_val=self._solved, obj_val=0.0, run_time=0.0, iter=0),
        )
        solution = extra["chain"].invert(raw, extra["inverse"])
        value = solution.primal_vars.get(variable.id)
        if value is None:
            raise FastPathUnavailable(f"variable {variable.name()} not in the primal vector")
        entries = np.asarray(value, dtype=np.float64).ravel(order="F")
        index = np.rint(entries).astype(np.intp)
        if (
            entries.size != variable.size
            or not np.array_equal(index, entries)
            or np.unique(index).size != index.size
            or index.min() < 0
            or index.max() >= n
        ):
            raise FastPathUnavailable(
                f"variable {variable.name()} is not a slice of the primal vector"
            )
        return index

    def vectors(self, p: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """OSQP's ``q``, ``l``, ``u`` at the stacked parameter values ``p``."""
        stacked = self.base + self.M @ p
        q = stacked[: self.n]
        u = stacked[self.n :]
        lower = self._lower.copy()
        lower[: self.n_eq] = u[: self.n_eq]
        return q, lower, u

    def setup(self, p: FloatArray) -> None:
        """A new OSQP object (cold start), set up at ``p`` with the current `OSQP_SETTINGS`."""
        q, lower, upper = self.vectors(p)
        solver = self._osqp.OSQP()
        settings = {**OSQP_SETTINGS, "verbose": False, "warm_starting": True}
        try:
            solver.setup(P=self.P, q=q, A=self.A, l=lower, u=upper, **settings)
        except (self._osqp.OSQPException, ValueError) as exc:
            raise self._solver_error(f"OSQP setup failed: {exc!r}") from exc
        self.solver = solver
        self._warm = None

    def solve(self, p: FloatArray) -> tuple[str, FloatArray | None, FloatArray | None]:
        """Solve at ``p``: cvxpy status, planned accelerations and speeds (``None`` unless
        the status is accepted).

        Like cvxpy's OSQP interface it warm-starts from the previous solution if that was
        optimal, and raises ``cvxpy.error.SolverError`` where cvxpy would.
        """
        solver = self.solver
        if solver is None:
            raise self._solver_error("OSQP is not set up")
        q, lower, upper = self.vectors(p)
        warm, self._warm = self._warm, None
        try:
            solver.update(q=q, l=lower, u=upper)
            if warm is not None:
                solver.warm_start(x=warm[0], y=warm[1])
            results = solver.solve(raise_error=False)
        except (self._osqp.OSQPException, ValueError) as exc:
            raise self._solver_error(f"OSQP failed: {exc!r}") from exc
        status_val = int(results.info.status_val)
        status = self._status_map.get(status_val, "solver_error")
        if status == "solver_error":  # cvxpy raises here too
            raise self._solver_error(f"Solver 'OSQP' failed (status {results.info.status})")
        if status not in ACCEPTED_STATUSES:
            return status, None, None
        x = np.array(results.x, dtype=np.float64)
        if status_val == self._solved:
            self._warm = (x, np.array(results.y, dtype=np.float64))
        return status, x[self.accel_index], x[self.speed_index]


def assign_parameters(parameters: tuple[cp.Parameter, ...], values: FloatArray) -> None:
    """Give ``parameters`` the stacked ``values`` (each parameter a copy of its slice)."""
    offset = 0
    for prm in parameters:
        size = int(prm.size)
        chunk = values[offset : offset + size]
        prm.value = (
            float(chunk[0]) if prm.shape == () else chunk.reshape(prm.shape, order="F").copy()
        )
        offset += size


def _same_matrix(first: Any, second: Any) -> bool:
    """Whether two sparse matrices have the same shape and the same entries."""
    return bool(first.shape == second.shape and (first != second).nnz == 0)
