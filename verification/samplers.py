"""Samplers: where to evaluate next, behind one ask/tell interface.

A sampler proposes manoeuvres (`Proposal`: a family point, or for ``cvxpy`` a command
sequence), the campaign evaluates them and tells the sampler the outcomes (`Outcome`:
the robustness, and the closed-loop trajectories for ``cvxpy``). Samplers are deterministic
functions of their seed and of the outcomes told so far, which is what lets a campaign
resume: it replays the recorded outcomes into a fresh sampler and gets the same proposals.

=============  =============================================================================
id             what it does
=============  =============================================================================
``random``     uniform over the family's box (numpy ``default_rng(seed)``)
``sobol``      scrambled Sobol' sequence over the box (``scipy.stats.qmc.Sobol``, seeded)
``cem``        cross-entropy method: a truncated Gaussian per dimension, refitted each
               generation to the elite (lowest robustness) fraction with smoothing;
               importance weights (uniform / proposal density) kept for the failure rate
``annealing``  ``scipy.optimize.dual_annealing`` on the robustness, ``maxfun`` = budget
``hypothesis`` Hypothesis as a search engine: ``@given`` over the box (``st.floats``),
               ``target(-robustness)``, generate + target + shrink phases, no database
``bayes``      Bayesian optimisation: a Gaussian process (Matern 5/2, numpy) fitted to the
               robustness, next point by expected improvement; a Sobol' design first
``cvxpy``      worst-case longitudinal acceleration sequence of the adversary, a convex
               program re-solved against the ego's latest closed-loop trajectory
=============  =============================================================================

``annealing`` and ``hypothesis`` run their optimiser in a helper thread that blocks on
every evaluation it asks for, so that they fit ask/tell (one proposal at a time).
"""

from __future__ import annotations

import math
import queue
import threading
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.config import ConfigError, check_bounds, from_mapping, param
from marl_ribppo.registry import Registry
from marl_ribppo.vehicle import MAX_SPEED
from verification.families import ManoeuvreFamily, longitudinal_families

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Proposal:
    """One manoeuvre to evaluate."""

    point: tuple[float, ...] | None = None
    """Family parameters, in the family's dimension order."""
    commands: tuple[float, ...] | None = None
    """The first adversary's acceleration per policy step [m/s^2] (``cvxpy``)."""
    log_weight: float | None = None
    """log(uniform density / proposal density) of the point (``cem``), for estimates."""


@dataclass(frozen=True)
class Outcome:
    """What the campaign tells a sampler about one evaluated proposal."""

    robustness: float
    feedback: dict[str, list[float]] | None = None


class Sampler(ABC):
    """Ask for proposals, tell their outcomes (see the module docstring)."""

    name: ClassVar[str]
    Params: ClassVar[type | None] = None
    """The sampler's parameter dataclass (``--sampler-param NAME=VALUE``), None without any."""
    needs_feedback: ClassVar[bool] = False
    """Whether `tell` needs the closed-loop trajectories of each evaluation."""
    uniform: ClassVar[bool] = False
    """Whether proposals are uniform over the box (a Clopper-Pearson failure rate holds)."""
    max_dimensions: ClassVar[int | None] = None
    """The largest box the sampler scales to (None: any)."""
    importance_weighted: ClassVar[bool] = False
    """Whether proposals carry ``log_weight`` (an importance-weighted failure rate holds)."""

    @classmethod
    def refusal(cls, family: ManoeuvreFamily) -> str | None:
        """Why the sampler cannot search ``family``'s box (None: it can)."""
        if cls.max_dimensions is not None and family.ndim > cls.max_dimensions:
            return (
                f"family {family.id!r} has {family.ndim} dimensions, more than the "
                f"{cls.max_dimensions} it scales to"
            )
        return None

    @classmethod
    def check_family(cls, family: ManoeuvreFamily) -> None:
        """Raise `ConfigError` when the sampler cannot search ``family``'s box."""
        reason = cls.refusal(family)
        if reason is not None:
            raise ConfigError(
                f"sampler {cls.name}: {reason}; use one of {', '.join(samplers_for(family))}"
            )

    def __init__(
        self,
        family: ManoeuvreFamily,
        budget: int,
        seed: int,
        params: Any = None,
        policy_period: float = 0.5,
    ) -> None:
        self.check_family(family)
        self.family = family
        self.budget = int(budget)
        self.seed = int(seed)
        self.low = family.low
        self.high = family.high
        self.policy_period = float(policy_period)
        """Seconds per policy step of the scenario under test."""
        if self.Params is not None:
            self.params = params if params is not None else self.Params()

    @property
    def nominal_commands(self) -> list[float] | None:
        """The nominal command sequence that command proposals shrink towards (None: the
        sampler proposes family points, which shrink towards the family's benign point)."""
        return None

    def _to_point(self, u: FloatArray) -> tuple[float, ...]:
        x = self.low + np.clip(u, 0.0, 1.0) * (self.high - self.low)
        return tuple(float(v) for v in x)

    @abstractmethod
    def ask(self, n: int) -> list[Proposal]:
        """Up to ``n`` proposals (fewer when the sampler works one at a time; [] when done)."""

    @abstractmethod
    def tell(self, proposals: Sequence[Proposal], outcomes: Sequence[Outcome]) -> None:
        """The outcomes of the proposals of the last `ask`, in order."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release helper threads (called when the budget is spent)."""


# --------------------------------------------------------------------------- uniform


class RandomSampler(Sampler):
    """Uniform over the box."""

    name = "random"
    uniform = True

    def __init__(
        self,
        family: ManoeuvreFamily,
        budget: int,
        seed: int,
        params: Any = None,
        policy_period: float = 0.5,
    ) -> None:
        super().__init__(family, budget, seed, params, policy_period)
        self.rng = np.random.default_rng(seed)

    def ask(self, n: int) -> list[Proposal]:
        u = self.rng.random((n, self.family.ndim))
        return [Proposal(point=self._to_point(row)) for row in u]

    def tell(self, proposals: Sequence[Proposal], outcomes: Sequence[Outcome]) -> None:
        pass


class SobolSampler(Sampler):
    """Scrambled Sobol' points over the box (scipy.stats.qmc), drawn in sequence order."""

    name = "sobol"
    uniform = True

    def __init__(
        self,
        family: ManoeuvreFamily,
        budget: int,
        seed: int,
        params: Any = None,
        policy_period: float = 0.5,
    ) -> None:
        super().__init__(family, budget, seed, params, policy_period)
        from scipy.stats import qmc

        self.engine = qmc.Sobol(d=family.ndim, scramble=True, seed=seed)

    def ask(self, n: int) -> list[Proposal]:
        import warnings

        with warnings.catch_warnings():
            # Balance properties need powers of 2; the sequence order is what matters here.
            warnings.simplefilter("ignore", UserWarning)
            u = self.engine.random(n)
        return [Proposal(point=self._to_point(row)) for row in u]

    def tell(self, proposals: Sequence[Proposal], outcomes: Sequence[Outcome]) -> None:
        pass


# --------------------------------------------------------------------------- CEM


@dataclass(frozen=True)
class CEMParams:
    """Cross-entropy method settings (in the unit cube of the box)."""

    population: int = param(20, lo=2, hi=10_000)
    """Points per generation."""
    elite_fraction: float = param(0.2, lo=0.01, hi=1.0)
    """Fraction of a generation (the lowest robustness) the next one is fitted to."""
    smoothing: float = param(0.7, lo=0.0, lo_open=True, hi=1.0)
    """Weight of the elite fit in the update (1 - smoothing stays on the old one)."""
    init_std: float = param(0.5, lo=0.01, hi=10.0)
    """Initial standard deviation per dimension (unit cube; the mean starts at the centre)."""
    min_std: float = param(0.03, lo=1e-6, hi=1.0)
    """Floor on the standard deviation (keeps exploring)."""
    min_prob: float = param(0.02, lo=0.0, hi=0.2)
    """Floor on a categorical cell's probability (keeps every category reachable)."""

    def __post_init__(self) -> None:
        check_bounds(self, "cem")
        if self.min_std > self.init_std:
            raise ConfigError(
                f"cem.min_std: {self.min_std:g} is above init_std {self.init_std:g}; the floor "
                "must not exceed the starting spread"
            )


class CEMSampler(Sampler):
    """Cross-entropy method with a truncated Gaussian per dimension.

    Generation ``g`` draws ``population`` points from ``prod_d N(mu_d, sigma_d)`` truncated
    to [0, 1]; the elite is the ``elite_fraction`` with the lowest robustness, or every
    failing point once there are more failures than that (the level has reached 0, as in
    the rare-event CEM). Then ``mu <- s * mean(elite) + (1 - s) * mu`` and likewise for
    sigma (floored at ``min_std``). Each point carries ``log_weight = -log q(u)``, the log of
    uniform over proposal density, for the importance-sampling failure rate.
    """

    name = "cem"
    Params = CEMParams
    params: CEMParams
    importance_weighted = True

    def __init__(
        self,
        family: ManoeuvreFamily,
        budget: int,
        seed: int,
        params: CEMParams | None = None,
        policy_period: float = 0.5,
    ) -> None:
        super().__init__(family, budget, seed, params, policy_period)
        self.rng = np.random.default_rng(seed)
        d = family.ndim
        self.mean = np.full(d, 0.5)
        self.std = np.full(d, self.params.init_std)
        cats = family.categories
        self.categorical = np.flatnonzero(cats > 0)
        """Dimensions drawn as categories (a probability per cell)."""
        self.continuous = np.flatnonzero(cats == 0)
        self.k = int(cats.max()) if self.categorical.size else 0
        # probs[i, c]: probability of cell c of categorical dimension categorical[i]
        # (cells beyond a dimension's count stay 0).
        self.probs = np.zeros((self.categorical.size, max(self.k, 1)))
        for i, dim in enumerate(self.categorical):
            self.probs[i, : cats[dim]] = 1.0 / cats[dim]
        self.cells = cats[self.categorical]
        self._pending: list[tuple[FloatArray, float]] = []  # the current generation's draws
        self._results: list[tuple[FloatArray, float]] = []  # and their robustness
        self._generation: list[tuple[FloatArray, float]] = []
        self.generations = 0

    def _draw_generation(self) -> None:
        from scipy.stats import truncnorm

        n, d = self.params.population, self.family.ndim
        u = np.empty((n, d))
        log_q = np.zeros(n)
        cont = self.continuous
        if cont.size:
            mean, std = self.mean[cont], self.std[cont]
            a, b = (0.0 - mean) / std, (1.0 - mean) / std
            uc = truncnorm.rvs(
                a, b, loc=mean, scale=std, size=(n, cont.size), random_state=self.rng
            )
            u[:, cont] = uc
            log_q += truncnorm.logpdf(uc, a, b, loc=mean, scale=std).sum(axis=1)
        if self.categorical.size:
            # A cell by its probability, then uniform inside it: the density of u in cell c
            # of a k-cell coordinate is p_c * k.
            cdf = np.cumsum(self.probs, axis=1)
            draws = self.rng.random((n, self.categorical.size))
            cells = np.minimum((draws[:, :, None] > cdf[None]).sum(axis=2), self.cells - 1)
            inside = self.rng.random((n, self.categorical.size))
            u[:, self.categorical] = (cells + inside) / self.cells
            p = self.probs[np.arange(self.categorical.size), cells]
            log_q += np.log(p * self.cells).sum(axis=1)
        self._generation = [(u[i], float(-log_q[i])) for i in range(n)]

    def ask(self, n: int) -> list[Proposal]:
        if not self._pending and not self._results:
            self._draw_generation()
            self._pending = list(self._generation)
        batch, self._pending = self._pending[:n], self._pending[n:]
        return [Proposal(point=self._to_point(u), log_weight=lw) for u, lw in batch]

    def tell(self, proposals: Sequence[Proposal], outcomes: Sequence[Outcome]) -> None:
        for prop, out in zip(proposals, outcomes, strict=True):
            assert prop.point is not None
            u = (np.asarray(prop.point) - self.low) / (self.high - self.low)
            self._results.append((u, out.robustness))
        if self._pending or len(self._results) < len(self._generation):
            return
        p = self.params
        r = np.array([rb for _, rb in self._results])
        us = np.stack([u for u, _ in self._results])
        n_elite = max(1, math.ceil(p.elite_fraction * len(r)))
        order = np.argsort(r, kind="stable")
        failing = int(np.sum(r < 0.0))
        elite = us[order[: max(n_elite, failing)]]
        s = p.smoothing
        self.mean = s * elite.mean(axis=0) + (1.0 - s) * self.mean
        self.std = np.maximum(s * elite.std(axis=0) + (1.0 - s) * self.std, p.min_std)
        if self.categorical.size:
            cells = np.minimum(
                np.floor(elite[:, self.categorical] * self.cells).astype(np.int64), self.cells - 1
            )
            freq = np.zeros_like(self.probs)
            for i in range(self.categorical.size):
                freq[i, : self.cells[i]] = np.bincount(cells[:, i], minlength=self.cells[i])
            freq /= len(elite)
            probs = s * freq + (1.0 - s) * self.probs
            # The floor keeps every cell reachable (the categorical min_std), then renormalise.
            valid = np.arange(probs.shape[1])[None, :] < self.cells[:, None]
            probs = np.where(valid, np.maximum(probs, p.min_prob), 0.0)
            self.probs = probs / probs.sum(axis=1, keepdims=True)
        self._results = []
        self.generations += 1


# --------------------------------------------------------------------------- threaded


class _Stopped(BaseException):
    """Raised inside the helper thread's objective when the campaign stops it.

    A BaseException, so that Hypothesis does not take it for a failing example.
    """


_DONE = object()


class _ThreadedSampler(Sampler):
    """A blocking optimiser run in a helper thread, seen from outside as ask/tell.

    The optimiser calls ``self._objective(x)`` (x a point of the box); each call posts the
    point to the campaign and waits for its robustness. When the optimiser returns (or the
    budget is spent, or `close` is called) the sampler is done.
    """

    def __init__(
        self,
        family: ManoeuvreFamily,
        budget: int,
        seed: int,
        params: Any = None,
        policy_period: float = 0.5,
    ) -> None:
        super().__init__(family, budget, seed, params, policy_period)
        self._requests: queue.Queue[Any] = queue.Queue()
        self._replies: queue.Queue[Any] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._asked = 0
        self._waiting = False
        self._done = False
        self._stop = False
        self.error: BaseException | None = None

    @abstractmethod
    def _optimise(self) -> None:
        """Run the optimiser (in the helper thread), calling ``self._objective``."""

    def _objective(self, x: tuple[float, ...]) -> float:
        if self._stop or self._asked >= self.budget:
            raise _Stopped
        self._asked += 1
        self._requests.put(tuple(float(v) for v in x))
        reply = self._replies.get()
        if reply is _DONE:
            self._stop = True
            raise _Stopped
        return float(reply)

    def _main(self) -> None:
        try:
            self._optimise()
        except _Stopped:
            pass
        except BaseException as exc:  # surfaced to the campaign by `ask`
            self.error = exc
        finally:
            self._requests.put(_DONE)

    def ask(self, n: int) -> list[Proposal]:
        if self._done:
            return []
        if self._waiting:
            raise RuntimeError(f"{self.name}: ask() called again before tell()")
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._main, name=f"sampler-{self.name}", daemon=True
            )
            self._thread.start()
        item = self._requests.get()
        if item is _DONE:
            self._done = True
            self._thread.join()
            if self.error is not None:
                raise RuntimeError(f"sampler {self.name} failed: {self.error!r}") from self.error
            return []
        self._waiting = True
        return [Proposal(point=item)]

    def tell(self, proposals: Sequence[Proposal], outcomes: Sequence[Outcome]) -> None:
        if not self._waiting:
            raise RuntimeError(f"{self.name}: tell() without a pending ask()")
        (outcome,) = outcomes
        self._waiting = False
        self._replies.put(outcome.robustness)

    def close(self) -> None:
        self._stop = True
        if self._thread is not None and self._thread.is_alive():
            self._waiting = False
            self._replies.put(_DONE)
            self._thread.join(timeout=30)
        self._done = True


class AnnealingSampler(_ThreadedSampler):
    """``scipy.optimize.dual_annealing`` on the robustness over the unit cube.

    ``maxfun`` is the budget; the seed seeds the annealer. Its local search (L-BFGS-B with
    finite differences) counts towards the budget like every other evaluation.
    """

    name = "annealing"

    def _optimise(self) -> None:
        from scipy.optimize import dual_annealing

        d = self.family.ndim
        dual_annealing(
            lambda u: self._objective(self._to_point(np.asarray(u))),
            bounds=[(0.0, 1.0)] * d,
            maxfun=self.budget,
            rng=np.random.default_rng(self.seed),
        )


class HypothesisSampler(_ThreadedSampler):
    """Hypothesis as a search engine over the family's box.

    ``@given`` draws ``st.floats(low, high)`` per dimension; the test body asks for the
    evaluation, calls ``hypothesis.target(-robustness)`` (so Hypothesis's targeted phase
    drives towards failures) and fails when the robustness is negative, after which
    Hypothesis shrinks the failure. ``max_examples`` is the budget; no example database,
    seeded (``hypothesis.seed``), no deadline and no health checks, so the search is a
    deterministic function of the seed and the outcomes. The campaign records every failing
    evaluation as a counterexample, the shrunk ones included.
    """

    name = "hypothesis"

    def _optimise(self) -> None:
        import hypothesis
        from hypothesis import HealthCheck, Phase, given, settings
        from hypothesis import strategies as st

        dims = self.family.dimensions

        def coordinate(d: Any) -> Any:
            # A categorical coordinate is drawn as its category (the cell's centre), so that
            # Hypothesis shrinks it towards category 0 (free: slot absent, IDLE).
            if d.categories:
                return st.integers(0, d.categories - 1).map(d.cell_centre)
            return st.floats(d.low, d.high, allow_nan=False)

        @settings(
            max_examples=self.budget,
            database=None,
            deadline=None,
            derandomize=False,
            phases=[Phase.generate, Phase.target, Phase.shrink],
            suppress_health_check=list(HealthCheck),
            report_multiple_bugs=False,
            print_blob=False,
            verbosity=hypothesis.Verbosity.quiet,
        )
        @hypothesis.seed(self.seed)
        @given(st.tuples(*(coordinate(d) for d in dims)))
        def probe(x: tuple[float, ...]) -> None:
            r = self._objective(x)
            hypothesis.target(-r, label="-robustness")
            assert r >= 0.0, f"counterexample with robustness {r}"

        try:
            probe()
        except Exception:  # the shrunk failure ends the search (every failure is recorded)
            pass


# --------------------------------------------------------------------------- Bayesian


@dataclass(frozen=True)
class BayesParams:
    """Bayesian optimisation settings (in the unit cube of the box)."""

    initial: int = param(5, lo=1, hi=10_000)
    """Points of the initial design (scrambled Sobol', seeded) before the model is used."""
    candidates: int = param(1000, lo=10, hi=1_000_000)
    """Uniform candidate points per step; as many again are drawn around the best points."""
    local_scale: float = param(0.05, lo=1e-4, hi=1.0)
    """Standard deviation of the candidates drawn around the best points (unit cube)."""
    xi: float = param(0.01, lo=0.0, hi=10.0)
    """Exploration offset of the expected improvement (standardised units)."""

    def __post_init__(self) -> None:
        check_bounds(self, "bayes")


def _matern52(a: FloatArray, b: FloatArray, lengths: FloatArray, amplitude: float) -> FloatArray:
    """Matern 5/2 kernel with one length scale per dimension."""
    d = a[:, None, :] / lengths - b[None, :, :] / lengths
    r = np.sqrt(np.maximum(np.sum(d * d, axis=-1), 0.0))
    s5 = math.sqrt(5.0) * r
    return np.asarray(amplitude * (1.0 + s5 + 5.0 / 3.0 * r * r) * np.exp(-s5))


class _GaussianProcess:
    """Zero-mean GP on standardised outputs; hyperparameters by maximum marginal likelihood
    (L-BFGS-B over log length scales, log amplitude and log noise, warm-started)."""

    BOUNDS = ((math.log(0.02), math.log(5.0)), (math.log(0.05), math.log(20.0)))
    NOISE = (math.log(1e-6), math.log(0.5))

    def __init__(self, d: int) -> None:
        self.theta = np.array([math.log(0.3)] * d + [0.0, math.log(1e-3)])
        self.d = d

    def _unpack(self, theta: FloatArray) -> tuple[FloatArray, float, float]:
        return np.exp(theta[: self.d]), float(np.exp(theta[self.d])), float(np.exp(theta[-1]))

    def _nll(self, theta: FloatArray, x: FloatArray, y: FloatArray) -> float:
        lengths, amplitude, noise = self._unpack(theta)
        k = _matern52(x, x, lengths, amplitude) + (noise + 1e-9) * np.eye(len(x))
        try:
            chol = np.linalg.cholesky(k)
        except np.linalg.LinAlgError:
            return 1e10
        alpha = np.linalg.solve(chol.T, np.linalg.solve(chol, y))
        return float(0.5 * y @ alpha + np.log(np.diag(chol)).sum())

    def fit(self, x: FloatArray, y: FloatArray, tune: bool = True) -> None:
        """Condition on ``(x, y)``; with ``tune``, first refit the hyperparameters."""
        from scipy.optimize import minimize

        bounds = [self.BOUNDS[0]] * self.d + [self.BOUNDS[1], self.NOISE]
        start = np.clip(self.theta, [b[0] for b in bounds], [b[1] for b in bounds])
        self.theta = start
        if tune:
            result = minimize(
                self._nll,
                start,
                args=(x, y),
                method="L-BFGS-B",
                bounds=bounds,
                options={"maxiter": 50},
            )
            if np.all(np.isfinite(result.x)) and result.fun < self._nll(start, x, y):
                self.theta = np.asarray(result.x)
        lengths, amplitude, noise = self._unpack(self.theta)
        k = _matern52(x, x, lengths, amplitude) + (noise + 1e-9) * np.eye(len(x))
        self.x = x
        self.chol = np.linalg.cholesky(k)
        self.alpha = np.linalg.solve(self.chol.T, np.linalg.solve(self.chol, y))

    def predict(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        lengths, amplitude, _ = self._unpack(self.theta)
        ks = _matern52(z, self.x, lengths, amplitude)
        mean = ks @ self.alpha
        v = np.linalg.solve(self.chol, ks.T)
        var = np.maximum(amplitude - np.sum(v * v, axis=0), 1e-12)
        return mean, np.sqrt(var)


class BayesSampler(Sampler):
    """Bayesian optimisation: a Gaussian process with expected improvement (numpy, scipy).

    The first ``initial`` points are a scrambled Sobol' design (seeded). Then, one point at a
    time: the robustness values, compressed by ``sign(r) log(1 + |r|)`` and standardised,
    are fitted by a GP (Matern 5/2, one length scale per dimension, amplitude and noise by
    maximum marginal likelihood, refitted at each of the first 40 points and then at every
    tenth); the next point is the candidate with the highest expected
    improvement over the lowest value so far, among ``candidates`` uniform points and as
    many Gaussian perturbations (sd ``local_scale``) of the five lowest points, all drawn
    from ``default_rng(seed)``. Deterministic in the seed and the outcomes told.
    """

    name = "bayes"
    Params = BayesParams
    params: BayesParams
    max_dimensions = 32
    """The Gaussian process's length scales are fitted by marginal likelihood, one per
    dimension, on a few hundred points: beyond a few dozen dimensions the fit is noise."""

    def __init__(
        self,
        family: ManoeuvreFamily,
        budget: int,
        seed: int,
        params: BayesParams | None = None,
        policy_period: float = 0.5,
    ) -> None:
        super().__init__(family, budget, seed, params, policy_period)
        from scipy.stats import qmc

        d = family.ndim
        self.rng = np.random.default_rng(seed)
        engine = qmc.Sobol(d=d, scramble=True, seed=np.random.default_rng(seed))
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            self._design = list(engine.random(self.params.initial))
        self.gp = _GaussianProcess(d)
        self.x: list[FloatArray] = []
        self.y: list[float] = []
        self._asked = 0

    def _next_point(self) -> FloatArray:
        p, d = self.params, self.family.ndim
        x = np.stack(self.x)
        r = np.asarray(self.y)
        y = np.sign(r) * np.log1p(np.abs(r))
        scale = float(y.std())
        y = (y - y.mean()) / (scale if scale > 1e-12 else 1.0)
        n = len(x)
        self.gp.fit(x, y, tune=n <= 40 or n % 10 == 0)
        best = np.argsort(y, kind="stable")[:5]
        uniform = self.rng.random((p.candidates, d))
        around = x[best][self.rng.integers(0, len(best), p.candidates)]
        local = np.clip(around + p.local_scale * self.rng.standard_normal((p.candidates, d)), 0, 1)
        z = np.concatenate([uniform, local])
        mean, sd = self.gp.predict(z)
        from scipy.stats import norm

        gain = float(y.min()) - mean - p.xi
        score = gain / sd
        ei = gain * norm.cdf(score) + sd * norm.pdf(score)
        return np.asarray(z[int(np.argmax(ei))])

    def ask(self, n: int) -> list[Proposal]:
        if self._asked > len(self.x):
            raise RuntimeError(f"{self.name}: ask() called again before tell()")
        if self._design:
            batch, self._design = self._design[:n], self._design[n:]
        else:
            batch = [self._next_point()]
        self._asked += len(batch)
        return [Proposal(point=self._to_point(u)) for u in batch]

    def tell(self, proposals: Sequence[Proposal], outcomes: Sequence[Outcome]) -> None:
        for prop, out in zip(proposals, outcomes, strict=True):
            assert prop.point is not None
            self.x.append((np.asarray(prop.point) - self.low) / (self.high - self.low))
            self.y.append(float(out.robustness))


# --------------------------------------------------------------------------- cvxpy


@dataclass(frozen=True)
class WorstCaseParams:
    """The worst-case acceleration program of `CvxpySampler`."""

    accel_min: float = param(-8.0, lo=-10.0, hi=0.0, unit="m/s^2")
    """Hardest braking of the adversary [m/s^2] (RSS's brake_max)."""
    accel_max: float = param(3.0, lo=0.0, hi=10.0, unit="m/s^2")
    jerk_max: float = param(10.0, lo=0.1, hi=100.0, unit="m/s^3")
    """|a_k - a_{k-1}| <= jerk_max * dt."""
    plausibility: float = param(1.0, lo=1e-6, hi=100.0, unit="1/(m/s^2)")
    """Initial weight w of ||w (a - a_nom)||^2 (halved every round)."""
    min_plausibility: float = param(0.05, lo=1e-6, hi=100.0, unit="1/(m/s^2)")
    """The rounds stop when w falls below this."""
    softmin: float = param(2.0, lo=0.01, hi=100.0, unit="m")
    """Temperature of the soft-min weights over the predicted gaps [m]."""
    tolerance: float = param(0.05, lo=1e-6, hi=10.0, unit="m/s^2")
    """The iteration of a round stops when no command moves more than this."""
    max_iterations: int = param(6, lo=1, hi=100)
    """Iteration cap per round."""

    def __post_init__(self) -> None:
        check_bounds(self, "cvxpy")


class WorstCaseProgram:
    """The convex program behind `CvxpySampler`, built once with cvxpy Parameters (DPP).

    Variables: the adversary's accelerations ``a_0..a_{H-1}``, each held over one policy
    step of ``dt``. Double-integrator prediction from its initial speed ``v0``:
    ``v_k = v0 + dt sum_{j<k} a_j`` and positions ``x_k = x0 + v0 k dt + (S a)_k`` with
    ``S[k, j] = dt^2 (k - j - 1/2)`` for ``j < k``. The predicted gap to the ego along its
    latest closed-loop positions ``e_k`` is ``g_k = sign (x_k - e_k) - L`` (sign +1 for
    an adversary ahead, -1 behind); it is affine in ``a``::

        minimise    c^T g(a) + ||w a - b||^2          b = w a_nom (computed in numpy)
        subject to  accel_min <= a_k <= accel_max
                    |a_k - a_{k-1}| <= jerk_max dt      a_{-1} = a_init
                    0 <= v_k <= MAX_SPEED

    ``c`` are soft-min weights of the last closed-loop gaps (``exp(-(g_k - min g) / T)``,
    normalised), so the linear term pulls the closest approach closer. Only ``q = sign S^T
    c`` enters (the constant part of ``c^T g`` does not move the minimiser), so every
    Parameter enters affinely or multiplies the variable alone: ``problem.is_dpp()`` holds
    and cvxpy compiles the program once.
    """

    def __init__(self, horizon: int, dt: float, params: WorstCaseParams) -> None:
        import cvxpy as cp

        self.horizon, self.dt, self.params = horizon, dt, params
        h = horizon
        k = np.arange(1, h + 1)[:, None]
        j = np.arange(h)[None, :]
        self.S = np.where(j < k, dt * dt * (k - j - 0.5), 0.0)  # (H, H): x_k, k = 1..H
        cumsum = np.tril(np.ones((h, h)))
        self.a = cp.Variable(h, name="a")
        self.q = cp.Parameter(h, name="q")
        self.w = cp.Parameter(nonneg=True, name="w")
        self.b = cp.Parameter(h, name="b")
        self.v0 = cp.Parameter(name="v0")
        self.a_init = cp.Parameter(name="a_init")
        speed = self.v0 + dt * (cumsum @ self.a)
        jerk = params.jerk_max * dt
        constraints = [
            self.a >= params.accel_min,
            self.a <= params.accel_max,
            self.a[1:] - self.a[:-1] <= jerk,
            self.a[:-1] - self.a[1:] <= jerk,
            self.a[0] - self.a_init <= jerk,
            self.a_init - self.a[0] <= jerk,
            speed >= 0.0,
            speed <= MAX_SPEED,
        ]
        objective = cp.Minimize(self.q @ self.a + cp.sum_squares(self.w * self.a - self.b))
        self.problem = cp.Problem(objective, constraints)
        if not self.problem.is_dpp():  # pragma: no cover - guards the formulation
            raise RuntimeError("the worst-case program is not DPP")

    def solve(
        self,
        weights: FloatArray,
        sign: float,
        a_nom: FloatArray,
        w: float,
        v0: float,
        a_init: float,
    ) -> FloatArray:
        """The minimiser for soft-min ``weights`` over steps 1..H (see the class docstring)."""
        import cvxpy as cp

        p = self.params
        self.q.value = sign * (self.S.T @ weights)
        self.w.value = float(w)
        self.b.value = float(w) * np.asarray(a_nom, dtype=np.float64)
        self.v0.value = float(max(v0, 0.0))
        self.a_init.value = float(np.clip(a_init, p.accel_min, p.accel_max))
        try:
            self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:  # pragma: no cover - Clarabel is robust on this QP
            self.problem.solve(solver=cp.OSQP, eps_abs=1e-7, eps_rel=1e-7)
        if self.a.value is None:  # pragma: no cover
            raise RuntimeError(f"the worst-case program ended {self.problem.status}")
        # Rounded, so that the sequence (and the replay file) does not depend on the last
        # bits of the solver's arithmetic.
        return np.round(np.clip(self.a.value, p.accel_min, p.accel_max), 6)


class CvxpySampler(Sampler):
    """Worst-case acceleration sequences of the adversary, by iterated convex programs.

    1. Evaluate the family's benign point; the adversary's realised accelerations in that
       closed-loop trace are the nominal sequence ``a_nom`` (IDM-like), its initial speed
       and acceleration the program's ``v0`` and ``a_init``.
    2. A round with plausibility weight ``w``: solve `WorstCaseProgram` against the ego's
       latest closed-loop positions, replay the solution in the closed loop, and repeat
       until no command moves by more than ``tolerance`` or ``max_iterations``.
    3. Halve ``w`` (more aggressive, less plausible) and start the next round from the
       last trajectory, until ``w < min_plausibility``; then the sampler is done.

    Every replay is one evaluation; its counterexamples are explicit command sequences.
    """

    name = "cvxpy"
    Params = WorstCaseParams
    params: WorstCaseParams
    needs_feedback = True

    @classmethod
    def refusal(cls, family: ManoeuvreFamily) -> str | None:
        if family.longitudinal is None:
            return (
                f"family {family.id!r} has no longitudinal adversary (the program optimises "
                "the acceleration of one HDV in the ego's lane: families "
                f"{', '.join(longitudinal_families())})"
            )
        return None

    def __init__(
        self,
        family: ManoeuvreFamily,
        budget: int,
        seed: int,
        params: WorstCaseParams | None = None,
        policy_period: float = 0.5,
    ) -> None:
        super().__init__(family, budget, seed, params, policy_period)  # checks the family
        self.dt = self.policy_period
        self.horizon = round(family.duration / self.dt)
        self.sign = 1.0 if family.longitudinal == "ahead" else -1.0
        self.program: WorstCaseProgram | None = None
        self.w = self.params.plausibility
        self.iteration = 0
        self.nominal: FloatArray | None = None
        self.current: FloatArray | None = None
        self._feedback: dict[str, list[float]] | None = None
        self._v0 = 0.0
        self._a0 = 0.0
        self._started = False
        self._next: FloatArray | None = None
        self._done = False
        self.rounds: list[int] = []
        """Iterations each finished round took."""

    @property
    def nominal_commands(self) -> list[float] | None:
        return None if self.nominal is None else [float(v) for v in self.nominal]

    def ask(self, n: int) -> list[Proposal]:
        if self._done:
            return []
        if not self._started:
            self._started = True
            return [Proposal(point=self.family.benign)]
        assert self._next is not None
        return [Proposal(commands=tuple(float(v) for v in self._next))]

    def _weights(self, fb: dict[str, list[float]]) -> FloatArray:
        ego = np.asarray(fb["ego_x"])[1:]
        hdv = np.asarray(fb["hdv_x"])[1:]
        length = 0.5 * sum(fb["length"])
        gaps = self.sign * (hdv - ego) - length
        c = np.zeros(self.horizon)
        m = min(gaps.size, self.horizon)
        g = gaps[:m]
        c[:m] = np.exp(-(g - g.min()) / self.params.softmin)
        return np.asarray(c / c.sum())

    def _solve(self) -> FloatArray:
        if self.program is None:
            self.program = WorstCaseProgram(self.horizon, self.dt, self.params)
        assert self._feedback is not None and self.nominal is not None
        return self.program.solve(
            self._weights(self._feedback), self.sign, self.nominal, self.w, self._v0, self._a0
        )

    def tell(self, proposals: Sequence[Proposal], outcomes: Sequence[Outcome]) -> None:
        (prop,), (out,) = proposals, outcomes
        if out.feedback is None:
            raise RuntimeError(
                "the cvxpy sampler needs the closed-loop feedback of each evaluation"
            )
        self._feedback = out.feedback
        if prop.commands is None:
            # The benign run: its realised accelerations are the nominal sequence.
            ax = np.asarray(out.feedback["hdv_ax"])[1:]
            nominal = np.zeros(self.horizon)
            nominal[: min(ax.size, self.horizon)] = ax[: self.horizon]
            lo, hi = self.params.accel_min, self.params.accel_max
            self.nominal = np.asarray(np.round(np.clip(nominal, lo, hi), 6), dtype=np.float64)
            self._v0 = float(out.feedback["hdv_v"][0])
            self._a0 = float(out.feedback["hdv_ax"][0])
            self.current = self.nominal
            self.iteration = 0
            self._next = self._solve()
            return
        self.current = np.asarray(prop.commands)
        self.iteration += 1
        new = self._solve()
        moved = float(np.max(np.abs(new - self.current)))
        if moved <= self.params.tolerance or self.iteration >= self.params.max_iterations:
            self.rounds.append(self.iteration)
            self.w *= 0.5
            self.iteration = 0
            if self.w < self.params.min_plausibility:
                self._done = True
                return
            new = self._solve()
        self._next = new


# --------------------------------------------------------------------------- registry

SAMPLERS: Registry[type[Sampler]] = Registry("sampler", "samplers")
"""Every sampler by id (`register_sampler` adds one; the CLI, campaigns and the benchmark
read it)."""


def register_sampler(cls: type[Sampler]) -> type[Sampler]:
    """Add the `Sampler` subclass ``cls`` under ``cls.name`` (usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Sampler)):
        raise TypeError(f"register_sampler: {cls!r} is not a Sampler subclass")
    return SAMPLERS.register(cls.name, cls)


for _cls in (
    RandomSampler,
    SobolSampler,
    CEMSampler,
    AnnealingSampler,
    HypothesisSampler,
    BayesSampler,
    CvxpySampler,
):
    register_sampler(_cls)


def samplers_for(family: ManoeuvreFamily) -> list[str]:
    """The samplers that can search ``family``'s box."""
    return [name for name, cls in SAMPLERS.items() if cls.refusal(family) is None]


def sampler_class(name: str) -> type[Sampler]:
    """The sampler class called ``name``; a `ConfigError` with the nearest id otherwise."""
    return SAMPLERS.lookup(name)


def sampler_params(name: str, values: Mapping[str, Any] | None) -> Any:
    """The parameter dataclass of sampler ``name`` from ``values`` (None without parameters).

    A `ConfigError` names an unknown or out-of-range key, or a sampler that takes none.
    """
    cls = sampler_class(name)
    if cls.Params is None:
        if values:
            raise ConfigError(
                f"sampler_params: sampler {name!r} takes no parameters, got {', '.join(values)}"
            )
        return None
    return from_mapping(cls.Params, dict(values or {}), "sampler_params")


def make_sampler(
    name: str,
    family: ManoeuvreFamily,
    budget: int,
    seed: int,
    params: Mapping[str, Any] | None = None,
    policy_period: float = 0.5,
) -> Sampler:
    """A fresh sampler ``name`` for ``family``'s box, with its parameters and the scenario's
    policy period [s]."""
    return sampler_class(name)(
        family, budget, seed, sampler_params(name, params), policy_period=policy_period
    )
