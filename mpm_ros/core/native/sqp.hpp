// The SQP's iterations in C++: a second implementation of mpm_ros.core.sqp.SqpSolver.solve (the
// reference), for its default model (damped BFGS on the Lagrangian) and an exact QP (the dual
// active-set method of dual_qp.hpp in place of DAQP). Each iteration as the reference does it:
// the QP in the step box, elastic when its rows are inconsistent; the first-order test on the
// QP's multipliers; the penalty (Powell's rule, the descent condition, the cap); the
// backtracking line search on the ℓ1 merit with the projection onto the feet and one
// second-order correction; the step box; the refined linearization after a kink or a stall;
// the damped BFGS update with the multipliers held.
//
// An inconsistent QP, and the QPs after it until one is consistent, are solved by the
// caller's ``Relaxation`` when one is given and ``compiled_elastic`` is off (the reference's
// DAQP through a callback: the dense dual method is slow on the elastic form's many bounds
// and slow to find a QP inconsistent); the loop goes on in here.
//
// What it does not do it hands back (status HANDOFF, the state as at the start of the
// iteration, which the reference then repeats and the loop resumes after, SqpResume): a QP
// that neither the QP nor its elastic
// form solves (the reference falls back on OSQP), a stalled refined model with a rejected step
// to learn pieces from (the reference's enrich), and the final verdict of a stall (status
// VERDICT: the best-fitting multipliers, an NNLS, decide 'converged' or 'stalled').
//
// Kernel: evaluate_point, derivatives, probe, project_point, integrate, difference, step
// bounds, com_keys; see PostureKernel in kernel.cpp.
#pragma once

#include <Eigen/Dense>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <map>
#include <optional>

#include "dual_qp.hpp"

namespace mpm_native {

enum class SqpStatus { CONVERGED, STALLED, ITERATION_LIMIT, DEADLINE, QP_FAILURE, NONFINITE,
                       HANDOFF, VERDICT };
enum class RefineMode { KINK, ADAPTIVE, ALWAYS, NEVER };

inline const char* status_name(SqpStatus status) {
  switch (status) {
    case SqpStatus::CONVERGED: return "converged";
    case SqpStatus::STALLED: return "stalled";
    case SqpStatus::ITERATION_LIMIT: return "iteration_limit";
    case SqpStatus::DEADLINE: return "deadline";
    case SqpStatus::QP_FAILURE: return "qp_failure";
    case SqpStatus::NONFINITE: return "nonfinite";
    case SqpStatus::HANDOFF: return "handoff";
    case SqpStatus::VERDICT: return "verdict";
  }
  return "unknown";
}

// SqpSettings (mpm_ros.core.sqp), the fields this loop reads.
struct SqpOptions {
  int max_iterations = 200;
  double kkt_tolerance = 1e-4, eq_tolerance = 1e-8, ineq_tolerance = 1e-6;
  double max_step = 1.0, min_step = 1e-3, box_growth = 2.0, box_full_fraction = 0.5;
  double initial_hessian = 0.01, max_curvature = 1e4;
  RefineMode refine = RefineMode::KINK;
  double armijo = 1e-4, backtrack = 0.5;
  int max_backtracks = 12, max_enrichments = 3;
  double initial_penalty = 1.0, max_penalty = 1e4, penalty_margin = 1.1, penalty_memory = 0.5;
  double infeasible_penalty_growth = 2.0, penalty_descent = 0.5;
  double elastic_penalty = 10.0, elastic_penalty_factor = 10.0, elastic_penalty_cut = 0.1;
  double elastic_regularization = 1e-4;  // qp.ELASTIC_REGULARIZATION
  bool compiled_elastic = false;         // SqpSettings.compiled_elastic
  double gradient_scale = 1.0;           // the problem's
};

// A linearization (linearization.Linearization): values, the cost's gradient, J_h, the
// inequality rows (COM edges, then pieces) with their groups and keys, and the pieces.
template <class Values, class PiecesT>
struct SqpLinearization {
  Values ev;
  Eigen::VectorXd gradient;
  Eigen::MatrixXd eq_jacobian, ineq_jacobian;
  Eigen::VectorXd ineq;
  std::vector<long> groups, keys;
  PiecesT pieces;
  bool finite = false;
};

// The QP of one iteration (sqp.build_qp), dense.
struct SqpQp {
  Eigen::MatrixXd P, A_eq, A_in;
  Eigen::VectorXd c, b_eq, b_in, lower, upper;
  double objective(const Eigen::VectorXd& d) const { return 0.5 * d.dot(P * d) + c.dot(d); }
};

// The QP's rows hold to this: DAQP's default, the reference's. (Within it two exact solvers, or
// one from two starts, may stop on different active sets, the steps then apart by up to ~1e-2
// on the ill-conditioned models of BFGS, measured on S1's QPs; at 1e-9 rows that are
// dependent to round-off, such as a distance's two nearly equal pieces, made consistent QPs
// look inconsistent.)
inline constexpr double QP_PRIMAL_TOLERANCE = PRIMAL_TOLERANCE;

// Thrown where the reference must take over (the file's header); caught by the loop.
struct SqpHandoff {};

// Where a solve goes on after the reference took a handed-back iteration: the state it left
// (the point itself is the solve's x0, the BFGS matrix its hessian).
struct SqpResume {
  double penalty = 1.0, box = 1.0;
  bool refined = false;
  int evaluations = 1, iterations = 0;
};

template <class Kernel>
class SqpLoop {
 public:
  using Values = typename Kernel::Values;
  using PiecesT = typename Kernel::PiecesType;
  using Lin = SqpLinearization<Values, PiecesT>;
  using Clock = std::chrono::steady_clock;

  // The state one solve carries from iteration to iteration (sqp._Iterate), and the outcome.
  struct State {
    Lin lin;
    Eigen::MatrixXd bfgs;
    double penalty = 1.0, box = 1.0;
    bool refined = false;
    int evaluations = 1, enrichments = 0, iterations = 0;
    double kkt = std::numeric_limits<double>::infinity();
    SqpStatus status = SqpStatus::ITERATION_LIMIT;
    // The last QP's active rows (by key) and bounds: the next QP's warm start (the solution
    // is the same; only the QP's iterations change).
    std::vector<long> active_keys;
    std::vector<int> active_upper, active_lower;
  };

  // A QP's solution, and whether it is the elastic form's (the rows were inconsistent).
  struct QpAnswer {
    BoundedQpResult solution;
    bool relaxed = false;
  };

  // A QP solved elsewhere, from the QP and the penalty, elastic when its rows are inconsistent
  // (SqpSolver._solve_qp): the step's part of the solution (multipliers as in the QP's rows
  // and the step's bounds); ``solved`` false when no form was solved.
  using Relaxation = std::function<QpAnswer(const SqpQp&, double)>;

  SqpLoop(Kernel& kernel, const SqpOptions& options, Relaxation relax = {})
      : k_(kernel), s_(options), relax_(std::move(relax)) {}

  // The solve from x0 (sign −1 maximizes), cut at ``deadline`` or when ``should_stop`` says so
  // (asked once per iteration); ``hessian`` (empty: s·I) warm-starts the BFGS matrix.
  // ``resume``: go on from the reference's state at x0 (an iterate: not projected again).
  State solve(const Eigen::VectorXd& x0, double sign, Clock::time_point deadline,
              const std::function<bool()>& should_stop, const Eigen::MatrixXd& hessian,
              const std::optional<SqpResume>& resume = std::nullopt) {
    State it;
    relaxed_last_ = false;
    if (resume) {
      it.refined = resume->refined;
      it.lin = linearize(k_.evaluate_point(x0), it.refined);
      it.penalty = resume->penalty;
      it.box = resume->box;
      it.evaluations = resume->evaluations;
      it.iterations = resume->iterations;
    } else {
      Eigen::VectorXd projected;
      const bool moved = k_.project_point(x0, nullptr, projected);
      it.refined = s_.refine == RefineMode::ALWAYS;
      it.lin = linearize(k_.evaluate_point(moved ? projected : x0), it.refined);
      it.penalty = s_.initial_penalty;
      it.box = s_.max_step;
    }
    const Eigen::Index n = it.lin.gradient.size();
    it.bfgs = hessian.size() ? hessian : Eigen::MatrixXd(s_.initial_hessian *
                                                         Eigen::MatrixXd::Identity(n, n));
    it.status = it.lin.finite ? SqpStatus::ITERATION_LIMIT : SqpStatus::NONFINITE;
    while (it.status == SqpStatus::ITERATION_LIMIT && it.iterations < s_.max_iterations) {
      if (Clock::now() >= deadline || (should_stop && should_stop())) {
        it.status = SqpStatus::DEADLINE;
        break;
      }
      const State before = it;
      try {
        iterate(it, sign);
      } catch (const SqpHandoff&) {
        it = before;
        it.status = SqpStatus::HANDOFF;
      }
    }
    return it;
  }

  Lin linearize(const Values& ev, bool refine) {
    Lin lin;
    lin.ev = ev;
    lin.pieces = ev.witnesses;
    if (refine) lin.pieces = Kernel::concatenate(lin.pieces, k_.probe(ev.pairs, ev.distances,
                                                                      ev.witnesses));
    const auto d = k_.derivatives(ev.x, ev.torque, lin.pieces, false);
    lin.gradient = d.gradient;
    lin.eq_jacobian = d.eq_jacobian;
    const Eigen::Index n_com = d.com_values.size(), n_pieces = d.piece_values.size();
    lin.ineq.resize(n_com + n_pieces);
    lin.ineq << d.com_values, d.piece_values;
    lin.ineq_jacobian.resize(n_com + n_pieces, d.gradient.size());
    lin.ineq_jacobian << d.com_jacobian, d.piece_jacobian;
    for (Eigen::Index i = 0; i < n_com; ++i) {
      lin.groups.push_back(-1 - i);
      lin.keys.push_back(-1 - i);
    }
    for (Eigen::Index i = 0; i < n_pieces; ++i) {
      lin.groups.push_back(lin.pieces.pairs(i));
      lin.keys.push_back(Kernel::SLOTS_PER_PAIR * long(lin.pieces.pairs(i)) +
                         lin.pieces.slots(i));
    }
    lin.finite = ev.finite() && lin.gradient.allFinite() && lin.eq_jacobian.allFinite() &&
                 lin.ineq.allFinite() && lin.ineq_jacobian.allFinite();
    return lin;
  }

 private:

  struct Search {
    std::optional<Values> accepted;
    int tried = 0;
    double alpha = 0.0;
    bool rejected = false;  // a full step was evaluated and refused
    bool kink = false;
  };

  // One iteration (the body of SqpSolver.solve's loop).
  void iterate(State& it, double sign) {
    it.iterations += 1;
    const Lin& lin = it.lin;
    Eigen::VectorXd step_lower, step_upper;
    k_.step_bounds(lin.ev.x, step_lower, step_upper);
    SqpQp qp;
    qp.P = it.bfgs;
    qp.c = sign * lin.gradient;
    qp.A_eq = lin.eq_jacobian;
    qp.b_eq = -lin.ev.eq;
    qp.A_in = lin.ineq_jacobian;
    qp.b_in = -lin.ineq;
    qp.lower = step_lower.cwiseMax(-it.box);
    qp.upper = step_upper.cwiseMin(it.box);
    const QpAnswer answer = solve_qp(qp, it.penalty, warm_start(lin, it));
    const BoundedQpResult& solution = answer.solution;
    if (!solution.solved) {
      it.status = SqpStatus::QP_FAILURE;
      return;
    }
    if (!answer.relaxed) remember(lin, solution, it);
    it.kkt = kkt(lin, qp, solution, sign, step_lower, step_upper) / s_.gradient_scale;
    if (satisfied(lin.ev, it.kkt)) {
      it.status = SqpStatus::CONVERGED;
      return;
    }
    std::map<long, double> model_groups;
    const double removed = update_penalty(it, qp, solution, answer.relaxed, model_groups);
    const Search search = line_search(lin, qp, solution, model_groups, sign, it.penalty,
                                      removed);
    it.evaluations += search.tried;
    update_box(it, solution.x, search);
    if (!search.accepted) {
      recover(it, search);
      return;
    }
    if (search.kink && s_.refine == RefineMode::KINK) it.refined = true;
    it.enrichments = 0;
    Lin new_lin = linearize(*search.accepted, it.refined);
    if (new_lin.finite) update_bfgs(it, new_lin, solution, sign);
    it.lin = std::move(new_lin);
    if (!it.lin.finite) it.status = SqpStatus::NONFINITE;
  }

  BoundedQpResult bounded(const SqpQp& qp, const ActiveSet& start = {}) const {
    const auto timer = k_.qp_timer();
    if (!(qp.P.allFinite() && qp.c.allFinite() && qp.A_eq.allFinite() && qp.b_eq.allFinite() &&
          qp.A_in.allFinite() && qp.b_in.allFinite()))
      return BoundedQpResult();
    return solve_bounded_qp(qp.P, qp.c, qp.A_eq, qp.b_eq, qp.A_in, qp.b_in, qp.lower, qp.upper,
                            start, QP_PRIMAL_TOLERANCE);
  }

  // The rows (by key) and bounds active at a QP's solution: the next QP's warm start.
  static void remember(const Lin& lin, const BoundedQpResult& solution, State& it) {
    it.active_keys.clear();
    it.active_upper.clear();
    it.active_lower.clear();
    for (Eigen::Index r = 0; r < solution.ineq_multipliers.size(); ++r)
      if (solution.ineq_multipliers(r) > 0.0)
        it.active_keys.push_back(lin.keys[static_cast<std::size_t>(r)]);
    for (Eigen::Index j = 0; j < solution.bound_multipliers.size(); ++j) {
      if (solution.bound_multipliers(j) > 0.0) it.active_upper.push_back(static_cast<int>(j));
      if (solution.bound_multipliers(j) < 0.0) it.active_lower.push_back(static_cast<int>(j));
    }
  }

  // Those rows and bounds in the QP of ``lin``.
  static ActiveSet warm_start(const Lin& lin, const State& it) {
    ActiveSet start;
    start.upper = it.active_upper;
    start.lower = it.active_lower;
    for (std::size_t r = 0; r < lin.keys.size(); ++r)
      if (std::find(it.active_keys.begin(), it.active_keys.end(), lin.keys[r]) !=
          it.active_keys.end())
        start.rows.push_back(static_cast<int>(r));
    return start;
  }

  static ActiveSet active_set(const BoundedQpResult& solution) {
    ActiveSet out;
    for (Eigen::Index r = 0; r < solution.ineq_multipliers.size(); ++r)
      if (solution.ineq_multipliers(r) > 0.0) out.rows.push_back(static_cast<int>(r));
    for (Eigen::Index j = 0; j < solution.bound_multipliers.size(); ++j) {
      if (solution.bound_multipliers(j) > 0.0) out.upper.push_back(static_cast<int>(j));
      if (solution.bound_multipliers(j) < 0.0) out.lower.push_back(static_cast<int>(j));
    }
    return out;
  }

  // The ℓ1 elastic form (qp.elastic): z = [d | s⁺ | s⁻ | t], slacks priced at ``price``.
  SqpQp elastic(const SqpQp& qp, double price) const {
    const Eigen::Index n = qp.c.size(), me = qp.b_eq.size(), mi = qp.b_in.size();
    const Eigen::Index slacks = 2 * me + mi, size = n + slacks;
    SqpQp out;
    out.P = Eigen::MatrixXd::Zero(size, size);
    out.P.topLeftCorner(n, n) = qp.P;
    out.P.bottomRightCorner(slacks, slacks).diagonal().setConstant(s_.elastic_regularization);
    out.c = Eigen::VectorXd::Constant(size, price);
    out.c.head(n) = qp.c;
    out.A_eq = Eigen::MatrixXd::Zero(me, size);
    out.A_eq.leftCols(n) = qp.A_eq;
    out.A_eq.middleCols(n, me).diagonal().setConstant(-1.0);
    out.A_eq.middleCols(n + me, me).diagonal().setConstant(1.0);
    out.b_eq = qp.b_eq;
    out.A_in = Eigen::MatrixXd::Zero(mi, size);
    out.A_in.leftCols(n) = qp.A_in;
    out.A_in.rightCols(mi).diagonal().setConstant(-1.0);
    out.b_in = qp.b_in;
    out.lower = Eigen::VectorXd::Zero(size);
    out.lower.head(n) = qp.lower;
    out.upper = Eigen::VectorXd::Constant(size, std::numeric_limits<double>::infinity());
    out.upper.head(n) = qp.upper;
    return out;
  }

  // The QP's solution, elastic when its rows are inconsistent (SqpSolver._solve_qp).
  QpAnswer solve_qp(const SqpQp& qp, double penalty, const ActiveSet& start = {}) const {
    // The dense dual method is slower than DAQP on the elastic QP's many bounds (measured
    // 4.9 ms against ~1 ms per iteration from uniform starts) and slow to find a QP
    // inconsistent: without compiled_elastic DAQP solves the QP through the caller's
    // relaxation once one was inconsistent (until one is not), or the reference goes on.
    const bool outside = !s_.compiled_elastic && relax_;
    QpAnswer answer;
    if (!(outside && relaxed_last_)) {
      answer.solution = bounded(qp, start);
      if (answer.solution.solved) {
        relaxed_last_ = false;
        return answer;
      }
    }
    if (!s_.compiled_elastic) {
      if (!relax_) throw SqpHandoff();
      answer = relax_(qp, penalty);
      if (!answer.solution.solved) throw SqpHandoff();  // the reference tries OSQP
      relaxed_last_ = answer.relaxed;
      return answer;
    }
    answer.relaxed = true;
    // The elastic QP starts with every slack at 0 (its bound held) and the rows and bounds of
    // the warm start: the dual method's own start, the unconstrained minimum, puts the slacks
    // at −price / ELASTIC_REGULARIZATION (~ −1e6) and then takes each back one by one.
    const Eigen::Index n = qp.c.size();
    ActiveSet elastic_start = start;
    for (Eigen::Index j = n; j < n + 2 * qp.b_eq.size() + qp.b_in.size(); ++j)
      elastic_start.lower.push_back(static_cast<int>(j));
    double price = std::max(s_.elastic_penalty, s_.elastic_penalty_factor * penalty);
    BoundedQpResult relaxed = bounded(elastic(qp, price), elastic_start);
    while (!relaxed.solved && price > s_.elastic_penalty) {
      price = std::max(s_.elastic_penalty, s_.elastic_penalty_cut * price);
      relaxed = bounded(elastic(qp, price), elastic_start);
    }
    if (!relaxed.solved) throw SqpHandoff();  // the reference tries OSQP
    answer.solution.solved = true;
    answer.solution.x = relaxed.x.head(n);
    answer.solution.eq_multipliers = relaxed.eq_multipliers;
    answer.solution.ineq_multipliers = relaxed.ineq_multipliers;
    answer.solution.bound_multipliers = relaxed.bound_multipliers.head(n);
    return answer;
  }

  bool satisfied(const Values& ev, double kkt_value) const {
    return kkt_value <= s_.kkt_tolerance && ev.eq_violation() <= s_.eq_tolerance &&
           ev.ineq_violation() <= s_.ineq_tolerance;
  }

  // ‖∇L‖₂ with the QP's multipliers; bound multipliers of the step box alone dropped.
  static double kkt(const Lin& lin, const SqpQp& qp, const BoundedQpResult& solution,
                    double sign, const Eigen::VectorXd& step_lower,
                    const Eigen::VectorXd& step_upper) {
    const Eigen::VectorXd& d = solution.x;
    Eigen::VectorXd residual = sign * lin.gradient +
                               lin.eq_jacobian.transpose() * solution.eq_multipliers +
                               lin.ineq_jacobian.transpose() * solution.ineq_multipliers;
    for (Eigen::Index j = 0; j < d.size(); ++j) {
      const bool at_box = (d(j) >= qp.upper(j) - 1e-12 && qp.upper(j) < step_upper(j)) ||
                          (d(j) <= qp.lower(j) + 1e-12 && qp.lower(j) > step_lower(j));
      if (!at_box) residual(j) += solution.bound_multipliers(j);
    }
    return residual.norm();
  }

  // Each group's model value: the largest of its rows.
  static std::map<long, double> group_model(const Lin& lin, const Eigen::VectorXd& rows) {
    std::map<long, double> out;
    for (std::size_t r = 0; r < lin.groups.size(); ++r) {
      const double v = rows(static_cast<Eigen::Index>(r));
      auto found = out.find(lin.groups[r]);
      if (found == out.end())
        out.emplace(lin.groups[r], v);
      else
        found->second = std::max(found->second, v);
    }
    return out;
  }

  // ρ for the step (SqpSolver._update_penalty); returns the violation the step removes.
  double update_penalty(State& it, const SqpQp& qp, const BoundedQpResult& solution,
                        bool relaxed, std::map<long, double>& model_groups) const {
    const Lin& lin = it.lin;
    const Eigen::VectorXd& d = solution.x;
    if (!relaxed) {
      double largest = 0.0;
      if (solution.eq_multipliers.size())
        largest = std::max(largest, solution.eq_multipliers.cwiseAbs().maxCoeff());
      if (solution.ineq_multipliers.size())
        largest = std::max(largest, solution.ineq_multipliers.maxCoeff());
      const double target = s_.penalty_margin * largest;
      it.penalty = std::max(target, s_.penalty_memory * it.penalty +
                                        (1.0 - s_.penalty_memory) * target);
    } else {
      it.penalty *= s_.infeasible_penalty_growth;
    }
    model_groups = group_model(lin, lin.ineq + lin.ineq_jacobian * d);
    double model_violation = (lin.ev.eq + lin.eq_jacobian * d).cwiseAbs().sum();
    for (const auto& [key, value] : model_groups) model_violation += std::max(value, 0.0);
    const double removed = lin.ev.violation() - model_violation;
    const double quadratic = qp.objective(d);
    if (!relaxed && removed > 0.0 &&
        it.penalty * removed - quadratic < s_.penalty_descent * it.penalty * removed)
      it.penalty = std::max(it.penalty, quadratic / (1.0 - s_.penalty_descent) / removed);
    it.penalty = std::min(it.penalty, s_.max_penalty);
    return removed;
  }

  void update_box(State& it, const Eigen::VectorXd& d, const Search& search) const {
    const double longest = d.size() ? d.cwiseAbs().maxCoeff() : 0.0;
    if (search.accepted && search.alpha >= 1.0 && longest >= s_.box_full_fraction * it.box)
      it.box = std::min(s_.max_step, s_.box_growth * it.box);
    else if (search.accepted && search.alpha < 1.0)
      it.box = std::max(s_.min_step, search.alpha * longest);
  }

  // After a line search that accepted nothing (SqpSolver._recover): the refined model here;
  // enrichment and the final verdict by the reference.
  void recover(State& it, const Search& search) {
    if ((s_.refine == RefineMode::KINK || s_.refine == RefineMode::ADAPTIVE) && !it.refined) {
      it.refined = true;
      it.lin = linearize(it.lin.ev, true);
      return;
    }
    if (it.refined && search.rejected && it.enrichments < s_.max_enrichments)
      throw SqpHandoff();
    it.status = SqpStatus::VERDICT;
  }

  static double merit(const Values& ev, double sign, double penalty) {
    if (!ev.finite()) return std::numeric_limits<double>::infinity();
    return sign * ev.cost + penalty * ev.violation();
  }

  std::optional<Values> trial(const Lin& lin, const Eigen::VectorXd& dx) {
    Eigen::VectorXd moved;
    if (!k_.project_point(k_.integrate(lin.ev.x, dx), &lin.eq_jacobian, moved))
      return std::nullopt;
    return k_.evaluate_point(moved);
  }

  // Backtracking on the merit from the full step, with one second-order correction.
  Search line_search(const Lin& lin, const SqpQp& qp, const BoundedQpResult& solution,
                     const std::map<long, double>& model_groups, double sign, double penalty,
                     double removed) {
    Search out;
    const Eigen::VectorXd& d = solution.x;
    const double here = merit(lin.ev, sign, penalty);
    double slope = sign * lin.gradient.dot(d) - penalty * removed;
    if (!(slope < 0.0)) slope = -1e-12;
    double alpha = 1.0;
    for (int attempt = 0; attempt < s_.max_backtracks; ++attempt) {
      std::optional<Values> point = trial(lin, alpha * d);
      out.tried += 1;
      if (point && merit(*point, sign, penalty) <= here + s_.armijo * alpha * slope) {
        out.accepted = std::move(point);
        out.alpha = alpha;
        return out;
      }
      if (attempt == 0) out.rejected = point.has_value();
      if (attempt == 0 && point && point->finite() &&
          point->violation() > lin.ev.violation()) {
        std::optional<Eigen::VectorXd> corrected = second_order_correction(
            lin, qp, model_groups, *point, penalty, active_set(solution));
        if (corrected) {
          std::optional<Values> soc = trial(lin, *corrected);
          out.tried += 1;
          if (soc && merit(*soc, sign, penalty) <= here + s_.armijo * slope) {
            out.accepted = std::move(soc);
            out.alpha = 1.0;
            out.kink = false;
            return out;
          }
          out.kink = true;
        }
      }
      alpha *= s_.backtrack;
    }
    out.alpha = 0.0;
    return out;
  }

  // The QP again, every row of a group shifted by the group's model error at the trial.
  std::optional<Eigen::VectorXd> second_order_correction(
      const Lin& lin, const SqpQp& qp, const std::map<long, double>& model_groups,
      const Values& point, double penalty, const ActiveSet& start) const {
    std::map<long, double> shift;
    const std::vector<long> keys = k_.group_keys(point);
    for (std::size_t g = 0; g < keys.size(); ++g) {
      auto model = model_groups.find(keys[g]);
      if (model != model_groups.end())
        shift[keys[g]] = point.groups(static_cast<Eigen::Index>(g)) - model->second;
    }
    SqpQp corrected = qp;
    for (std::size_t r = 0; r < lin.groups.size(); ++r) {
      auto found = shift.find(lin.groups[r]);
      if (found != shift.end()) corrected.b_in(static_cast<Eigen::Index>(r)) -= found->second;
    }
    const QpAnswer answer = solve_qp(corrected, penalty, start);
    if (!answer.solution.solved) return std::nullopt;
    return answer.solution.x;
  }

  // ±∇f + J_hᵀν + Σ_r μ_r ∇g_r over the rows whose key has a multiplier.
  static Eigen::VectorXd lagrangian_gradient(const Lin& lin, double sign,
                                             const Eigen::VectorXd& eq_multipliers,
                                             const std::map<long, double>& row_multipliers) {
    Eigen::VectorXd grad = sign * lin.gradient + lin.eq_jacobian.transpose() * eq_multipliers;
    for (std::size_t r = 0; r < lin.keys.size(); ++r) {
      auto found = row_multipliers.find(lin.keys[r]);
      if (found != row_multipliers.end())
        grad += found->second * lin.ineq_jacobian.row(static_cast<Eigen::Index>(r)).transpose();
    }
    return grad;
  }

  // Damped BFGS on the Lagrangian's gradient change, the QP's multipliers held fixed.
  void update_bfgs(State& it, const Lin& new_lin, const BoundedQpResult& solution,
                   double sign) const {
    const Lin& lin = it.lin;
    std::map<long, double> row_mu;
    for (Eigen::Index r = 0; r < solution.ineq_multipliers.size(); ++r)
      if (solution.ineq_multipliers(r) > 0.0)
        row_mu[lin.keys[static_cast<std::size_t>(r)]] = solution.ineq_multipliers(r);
    const Eigen::VectorXd y =
        lagrangian_gradient(new_lin, sign, solution.eq_multipliers, row_mu) -
        lagrangian_gradient(lin, sign, solution.eq_multipliers, row_mu);
    damped_bfgs(it.bfgs, k_.difference(lin.ev.x, new_lin.ev.x), y);
    well_conditioned(it.bfgs);
  }

  // Powell's damped BFGS update (sqp.damped_bfgs), in place.
  void damped_bfgs(Eigen::MatrixXd& B, const Eigen::VectorXd& step,
                   Eigen::VectorXd y) const {
    const Eigen::VectorXd Bs = B * step;
    const double sBs = step.dot(Bs);
    if (!(sBs > 1e-16)) return;
    double sy = step.dot(y);
    if (sy > 0.0 && y.dot(y) > s_.max_curvature * sy) return;
    if (sy < 0.2 * sBs) {
      const double theta = 0.8 * sBs / (sBs - sy);
      y = theta * y + (1.0 - theta) * Bs;
      sy = step.dot(y);
    }
    B += -(Bs * Bs.transpose()) / sBs + (y * y.transpose()) / sy;
  }

  // B with its smallest eigenvalues raised to trace(B) / 1e8 (sqp._well_conditioned).
  void well_conditioned(Eigen::MatrixXd& B) const {
    const double lowest = std::max(B.trace() / 1e8, 1e-3 * s_.initial_hessian);
    Eigen::MatrixXd shifted = B;
    shifted.diagonal().array() -= lowest;
    if (Eigen::LLT<Eigen::MatrixXd>(shifted).info() == Eigen::Success) return;
    const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eigen(B);
    B = eigen.eigenvectors() * eigen.eigenvalues().cwiseMax(lowest).asDiagonal() *
        eigen.eigenvectors().transpose();
  }

  Kernel& k_;
  SqpOptions s_;
  Relaxation relax_;
  // Whether the last QP was handed to relax_ and came back elastic: the next goes there first
  // (a QP's solution does not depend on which exact solver found it; only the work does).
  mutable bool relaxed_last_ = false;
};

}  // namespace mpm_native
