"""The posture problem's inner loop compiled: evaluation, linearization, feet projection.

:class:`NativeEngine` does what :class:`~mpm_ros.core.problem.PostureProblem` does at every
trial point and iterate of a local solve — the kinematics of one q, the static torques with the
feet wrench QP, the collision pairs near contact with their witness pieces, the feet errors and
the support-polygon rows (:meth:`~NativeEngine.evaluate`); their derivatives
(:meth:`~NativeEngine.linearize`); the projection onto the feet (:meth:`~NativeEngine.project`)
— in one C++ call each (``mpm_ros/core/native/kernel.cpp``, built by ``pip install`` from
``setup.py`` against the ``pin`` and ``coal`` wheels). It works on the very pinocchio model
and collision geometry the Python terms use, and on the set-up they computed (each term's
``kernel_config``). The Python terms stay the reference implementation: ``test/test_native.py``
compares values, gradients, rows and projections of the two on random postures of several
robots, and ``ProblemSettings(engine='python')`` runs a whole search on the reference.

The wrench QP of the contact cost is solved by the kernel's own dual active-set method
(Goldfarb–Idnani, ``native/dual_qp.hpp``), tested against DAQP.

The SQP's iterations run in the kernel too (:meth:`~NativeEngine.sqp`, ``native/sqp.hpp``):
one call per local solve does what :class:`~mpm_ros.core.sqp.SqpSolver`'s loop does with its
default model (BFGS) and an exact QP — the dual method again, its bounds as rows, warm-started
from the previous QP's active set —, releasing the GIL and asking the cancel callback once per
iteration. It hands back to the Python loop, the reference, what it does not do (enrichment
after a stall, the stall's first-order verdict, OSQP for a QP that defeats the dual method);
``test/test_native_sqp.py`` compares the two loops. The kernel also skips the distance query
of a candidate pair whose last distance, less how far its two bodies moved since, is still
beyond the activation distance (the near pairs are unchanged: it could not have become one).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np
import pinocchio as pin  # also loads the libraries the extension links against

from mpm_ros.core.linearization import Evaluation, Linearization
from mpm_ros.core.qp import Relaxation
from mpm_ros.core.terms.collisions import Collisions, PairState, Pieces
from mpm_ros.core.terms.static_torque import TorqueState
from mpm_ros.core.types import FloatArray

try:
    from mpm_ros.core import _native  # type: ignore[attr-defined]
    IMPORT_ERROR = ''
except ImportError as exc:  # pragma: no cover - exercised where the extension is not built
    _native = None
    IMPORT_ERROR = str(exc)

Engine = Literal['auto', 'native', 'python']
# The reference loop's state at an iterate, for the compiled loop to go on from:
# (penalty, box, refined, evaluations, iterations) as in sqp._Iterate.
SqpResume = tuple[float, float, bool, int, int]
ENGINES: tuple[Engine, ...] = ('auto', 'native', 'python')


class KernelTerm(Protocol):
    """A term of the problem that the kernel computes: it hands over its own set-up."""

    def kernel_config(self) -> dict[str, object]:
        """The term's arrays and numbers, by the names the kernel reads."""


def available() -> bool:
    """Whether the compiled kernel was built and imports."""
    return _native is not None


@dataclass(frozen=True)
class NativeState:
    """What :meth:`NativeEngine.evaluate` keeps for :meth:`NativeEngine.linearize`.

    Attributes:
        torque: the static torques, wrenches and multipliers at the point.
        pairs: the pairs near contact and their distances.
        witnesses: each near pair's witness piece (slot 0), in the pairs' order.

    """

    torque: TorqueState
    pairs: PairState
    witnesses: Pieces


@dataclass(frozen=True)
class NativeRun:
    """Where the kernel's SQP loop stopped, and its state there (sqp._Iterate's fields).

    Attributes:
        status: an :data:`~mpm_ros.core.sqp.SqpStatus`, or 'handoff' (the reference SQP
            repeats the iteration that began at this state: the loop met a case it leaves to
            it) or 'verdict' (no step helps: the reference's first-order test decides).
        iterations: QP steps completed.
        evaluations: problem evaluations, trial points included.
        kkt: the last relative first-order residual.
        refined: whether the refined linearization is in use.
        enrichments: pieces added at this iterate so far.
        penalty: ρ of the merit.
        box: the step box Δ (radians or metres per tangent coordinate).
        bfgs: the quasi-Newton matrix.

    """

    status: str
    iterations: int
    evaluations: int
    kkt: float
    refined: bool
    enrichments: int
    penalty: float
    box: float
    bfgs: FloatArray


def _pieces(pairs: Any, points_a: Any, points_b: Any, normals_a: Any,
            slots: Any = None) -> Pieces:
    pair_ids = np.asarray(pairs, dtype=np.intp)
    return Pieces(pair_ids, np.zeros(pair_ids.size, dtype=np.intp) if slots is None
                  else np.asarray(slots, dtype=np.intp),
                  np.asarray(points_a, dtype=float).reshape(-1, 3),
                  np.asarray(points_b, dtype=float).reshape(-1, 3),
                  np.asarray(normals_a, dtype=float).reshape(-1, 3))


def _ints(values: Any) -> Any:
    return np.ascontiguousarray(values, dtype=np.int32)


class NativeEngine:
    """The compiled evaluation, linearization and projection of one posture problem."""

    def __init__(self, model: pin.Model, collisions: Collisions,
                 terms: Sequence[KernelTerm], settings: Mapping[str, object]) -> None:
        """Hand the model, the collision queries and the terms' set-up to a C++ kernel.

        ``terms``: the problem's terms, each giving its ``kernel_config``; ``settings``: the
        rest the kernel needs (``cost_scale``, the joint bounds ``lower`` and ``upper``).

        Raises:
            RuntimeError: the extension is not built (``IMPORT_ERROR`` says why).

        """
        if _native is None:
            raise RuntimeError(f'the compiled kernel is not available: {IMPORT_ERROR}')
        config: dict[str, object] = dict(settings)
        for term in (collisions, *terms):
            config.update(term.kernel_config())
        self._kernel = _native.PostureKernel(model, collisions.geom_model,
                                             collisions.query_data, config)
        self._com_keys = -1 - np.arange(np.asarray(config['com_offsets']).size)

    def evaluate(self, x: FloatArray) -> Evaluation:
        """Values at x (:meth:`PostureProblem.evaluate`)."""
        q = np.ascontiguousarray(x, dtype=float)
        return self._evaluation(q, self._kernel.evaluate(q))

    def _evaluation(self, q: FloatArray, values: Any) -> Evaluation:
        """The Evaluation of the kernel's values at q (its ``evaluate``'s tuple)."""
        (cost, eq, groups, pairs, distances, torques, wrenches, nu, active, slack, value,
         witness) = values
        pair_ids = np.asarray(pairs, dtype=np.intp)
        torque = TorqueState(np.zeros(0), torques, wrenches, nu,
                             np.asarray(active, dtype=np.intp), float(slack), float(value))
        state = NativeState(torque, PairState(pair_ids, distances), _pieces(*witness))
        return Evaluation(x=q, cost=float(cost), eq=eq,
                          group_keys=np.concatenate([self._com_keys, pair_ids]).astype(np.int64),
                          group_values=groups, state=state)

    def linearize(self, evaluation: Evaluation, pieces: Pieces, curvature: bool,
                  ) -> tuple[FloatArray, FloatArray | None, FloatArray, FloatArray, FloatArray,
                             FloatArray, FloatArray]:
        """(∇f, curvature model or None, J_h, COM rows, their Jacobian, piece rows, Jacobian).

        ``pieces`` are the rows' distance pieces (the witnesses, and probed ones when refined).
        """
        state: NativeState = evaluation.state
        torque = state.torque
        return self._kernel.linearize(
            evaluation.x, torque.torques, torque.wrenches, torque.equilibrium_multipliers,
            _ints(torque.active_rows), _ints(pieces.pairs), pieces.points_a, pieces.points_b,
            pieces.normals_a, curvature)

    def probe(self, evaluation: Evaluation) -> Pieces:
        """The probed pieces of the evaluation's pairs within the probe band."""
        state: NativeState = evaluation.state
        w = state.witnesses
        pairs, slots, points_a, points_b, normals_a = self._kernel.probe(
            evaluation.x, _ints(state.pairs.pairs), state.pairs.distances, w.points_a,
            w.points_b, w.normals_a)
        return _pieces(pairs, points_a, points_b, normals_a, slots)

    def rows(self, q: FloatArray, pieces: Pieces) -> tuple[FloatArray, FloatArray]:
        """Each piece's row margin − φ at q and its gradient."""
        values, jacobian = self._kernel.rows(np.ascontiguousarray(q, dtype=float),
                                             _ints(pieces.pairs), pieces.points_a,
                                             pieces.points_b, pieces.normals_a)
        return values, jacobian.reshape(len(pieces), -1)

    def lagrangian_gradients(self, points: FloatArray, pieces: Pieces, sign: float,
                             eq_multipliers: FloatArray,
                             row_multipliers: FloatArray) -> FloatArray:
        """±∇f + J_hᵀν + Σ μ_r ∇g_r at each row of ``points`` (m × nq), rows (m × nv).

        The rows g_r are the COM edges, then ``pieces`` (multipliers in that order); each
        point's torque state is its own, its distances are not needed.
        """
        points = np.ascontiguousarray(points, dtype=float)
        # reshaped: eigenpy hands a one-row matrix back as a vector.
        return np.asarray(self._kernel.lagrangian_gradients(
            points, float(sign), np.ascontiguousarray(eq_multipliers, dtype=float),
            np.ascontiguousarray(row_multipliers, dtype=float), _ints(pieces.pairs),
            pieces.points_a, pieces.points_b, pieces.normals_a)).reshape(len(points), -1)

    def pair_distances(self, q: FloatArray, pairs: Any) -> FloatArray:
        """The signed distances of exactly ``pairs`` at q, metres."""
        return np.asarray(self._kernel.pair_distances(np.ascontiguousarray(q, dtype=float),
                                                      _ints(pairs)))

    def sqp(self, x0: FloatArray, sign: float, options: Mapping[str, object], seconds: float,
            should_stop: Callable[[], bool] | None, hessian: FloatArray | None,
            relax: Relaxation | None = None, resume: SqpResume | None = None,
            ) -> tuple[NativeRun, Evaluation, Pieces]:
        """One local solve by the kernel's SQP loop (``native/sqp.hpp``).

        ``options``: the SQP's settings by name (:class:`~mpm_ros.core.sqp.SqpSettings`' fields,
        ``gradient_scale``, ``elastic_regularization``); ``seconds``: the time left (inf: no
        deadline); ``should_stop`` is asked once per iteration; ``relax`` (None: the iteration
        goes back to the caller) solves an inconsistent QP's elastic form
        (:data:`Relaxation`); ``resume`` goes on from the reference loop's iterate x0 (after an
        iteration handed back) instead of starting a solve there. Returns the loop's state, the
        values at its last point and that point's pieces (the rows of its linearization).
        """
        info, bfgs, values, x, pieces = self._kernel.sqp(
            np.ascontiguousarray(x0, dtype=float), float(sign), dict(options), float(seconds),
            should_stop, None if hessian is None else np.ascontiguousarray(hessian, dtype=float),
            relax, resume)
        status, iterations, evaluations, kkt, refined, enrichments, penalty, box = info
        run = NativeRun(str(status), int(iterations), int(evaluations), float(kkt),
                        bool(refined), int(enrichments), float(penalty), float(box),
                        np.asarray(bfgs))
        q = np.asarray(x, dtype=float)
        return run, self._evaluation(q, values), _pieces(pieces[0], pieces[2], pieces[3],
                                                          pieces[4], pieces[1])

    def timings(self) -> dict[str, tuple[float, int]]:
        """{part: (seconds, calls)} of the kernel's own timers since the last reset."""
        return {str(k): (float(v[0]), int(v[1])) for k, v in self._kernel.timings().items()}

    def reset_timings(self) -> None:
        """Zero the kernel's timers."""
        self._kernel.reset_timings()

    def project(self, x: FloatArray, near: Linearization | None = None) -> FloatArray | None:
        """X moved onto the feet's targets, None when they cannot be reached."""
        moved = self._kernel.project(np.ascontiguousarray(x, dtype=float),
                                     None if near is None else near.eq_jacobian)
        return None if moved is None else np.asarray(moved)


__all__ = ['ENGINES', 'Engine', 'NativeEngine', 'NativeRun', 'NativeState', 'SqpResume',
           'available']
