// A dense dual active-set QP solver (Goldfarb & Idnani, Math. Programming 27, 1983) for the
// small strictly convex QPs of the static-torque cost (the feet wrench distribution: 12
// variables, 6 equalities, 34 inequalities; its elastic form: 46 variables, 68 inequalities).
//
//     minimize  ½ xᵀ H x + cᵀ x   subject to  A_eq x = b_eq,  A_in x <= b_in      (H ≻ 0)
//
// Multipliers in the sign convention of mpm_ros.core.qp: H x + c + A_eqᵀ ν + A_inᵀ μ = 0,
// μ >= 0. The method starts from the equality-constrained minimum and adds the most violated
// inequality at a time, dropping the active ones whose multiplier would turn negative; every
// iterate is dual feasible, so the first primal-feasible one is optimal.
//
// Each step solves the KKT system of the active rows N by its Schur complement on a Cholesky
// factor H = L Lᵀ computed once: with M = L⁻¹N and S = MᵀM = R Rᵀ (R lower triangular, grown
// by one row when a row joins the active set, refactored when one leaves), the direction of
// row p is z = H⁻¹(a_p − N r), r = S⁻¹ NᵀH⁻¹ a_p. The active set stays linearly independent (a
// row dependent on it moves only the multipliers and drops a row), so S stays definite.
#pragma once

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace mpm_native {

struct DualQpResult {
  bool solved = false;     // false: the constraints are inconsistent (or the data is not finite)
  Eigen::VectorXd x;
  Eigen::VectorXd eq_multipliers;  // ν
  Eigen::VectorXd ineq_multipliers;  // μ >= 0, one per inequality row
  int iterations = 0;
};

// A warm start: rows given as ``initial`` start active when they are independent of the others
// and their multipliers at the minimum with them held are >= 0 (rows with a negative one leave,
// the most negative first), which is the dual-feasible start the method needs; the solution is
// the same, the iterations fewer when the rows are those of a nearby QP's solution.
//
// Tolerances: a row counts as satisfied within PRIMAL_TOLERANCE of its bound (DAQP's default
// primal tolerance, so that both solvers stop on the same active sets); a row is dependent on
// the active ones when its curvature along their null space is below DEPENDENT_SHARE of its
// curvature alone.
inline constexpr double PRIMAL_TOLERANCE = 1e-6;
inline constexpr double ZERO_TOLERANCE = 1e-12;
inline constexpr double DEPENDENT_SHARE = 1e-10;
inline constexpr int MAX_ITERATIONS = 200;

inline DualQpResult solve_dual_qp(const Eigen::MatrixXd& H, const Eigen::VectorXd& c,
                                  const Eigen::MatrixXd& A_eq, const Eigen::VectorXd& b_eq,
                                  const Eigen::MatrixXd& A_in, const Eigen::VectorXd& b_in,
                                  const std::vector<int>& initial = {},
                                  double primal_tolerance = PRIMAL_TOLERANCE) {
  using Eigen::Index;
  using Eigen::MatrixXd;
  using Eigen::VectorXd;
  const Index n = c.size(), me = b_eq.size(), mi = b_in.size();
  DualQpResult out;
  out.ineq_multipliers = VectorXd::Zero(mi);
  out.eq_multipliers = VectorXd::Zero(me);
  const Eigen::LLT<MatrixXd> llt(H);
  if (llt.info() != Eigen::Success || !c.allFinite() || !b_in.allFinite()) return out;
  const auto L = llt.matrixL();
  // The active rows: the equalities always, then inequality rows (indices into A_in), k in
  // all; M's and R's first k columns (rows) are in use (at most n: independent rows).
  std::vector<int> active;
  std::vector<bool> is_active(static_cast<std::size_t>(mi), false);
  VectorXd lambda;            // ν, then the active inequalities' μ, in the order of `active`
  MatrixXd M(n, n);           // L⁻¹ N, one column per active row
  MatrixXd R(n, n);           // S = MᵀM = R Rᵀ, lower triangular
  Index k = 0;
  const VectorXd free_c = L.solve(c);  // L⁻¹ c
  // S⁻¹ v by the two triangular solves with R.
  auto schur_solve = [&](const VectorXd& v) -> VectorXd {
    const VectorXd half = R.topLeftCorner(k, k).triangularView<Eigen::Lower>().solve(v);
    return R.topLeftCorner(k, k).transpose().triangularView<Eigen::Upper>().solve(half);
  };
  // A row joins: M gains m_a = L⁻¹a, R the row [wᵀ, ‖m_a − M r‖] with R w = Mᵀ m_a (that
  // norm squared is m_aᵀm_a − wᵀw, without the cancellation of the difference).
  auto append = [&](const VectorXd& m_a, const VectorXd& projection, const VectorXd& normal) {
    if (k) R.row(k).head(k) = R.topLeftCorner(k, k).triangularView<Eigen::Lower>()
                                  .solve(projection).transpose();
    R.row(k).tail(n - k).setZero();
    R(k, k) = normal.norm();
    M.col(k) = m_a;
    ++k;
  };
  // Whether m_a is independent of the active rows (its curvature along their null space is a
  // fair share of its curvature alone); fills Mᵀm_a, r = S⁻¹Mᵀm_a and m_a − M r.
  auto independent = [&](const VectorXd& m_a, VectorXd& projection, VectorXd& r,
                         VectorXd& normal) {
    projection = M.leftCols(k).transpose() * m_a;
    r = k ? schur_solve(projection) : VectorXd(0);
    normal = m_a - M.leftCols(k) * r;
    return k < n && normal.squaredNorm() > DEPENDENT_SHARE * m_a.squaredNorm();
  };
  // Column j of M leaves (an active row is dropped): R loses row j, and Givens rotations of
  // its columns (which keep R Rᵀ) bring the rows below back to lower-triangular form.
  auto remove_column = [&](Index j) {
    for (Index col = j; col + 1 < k; ++col) M.col(col) = M.col(col + 1);
    for (Index row = j; row + 1 < k; ++row) R.row(row).head(k) = R.row(row + 1).head(k);
    for (Index col = j; col + 1 < k; ++col) {
      const double a = R(col, col), b = R(col, col + 1);
      const double radius = std::hypot(a, b);
      if (radius == 0.0) continue;
      const double cosine = a / radius, sine = b / radius;
      for (Index row = col; row < k - 1; ++row) {
        const double u = R(row, col), v = R(row, col + 1);
        R(row, col) = cosine * u + sine * v;
        R(row, col + 1) = -sine * u + cosine * v;
      }
    }
    --k;  // (R's upper triangle is never read)
  };
  auto row_of = [&](int i) -> VectorXd { return A_in.row(i).transpose(); };
  VectorXd projection, r, normal;
  for (Index e = 0; e < me; ++e) {
    const VectorXd m_a = L.solve(VectorXd(A_eq.row(e).transpose()));
    if (!independent(m_a, projection, r, normal)) return out;  // rank-deficient equalities
    append(m_a, projection, normal);
  }
  // The start (warm: the rows of ``initial`` that are independent and keep μ >= 0): the
  // minimum with the active rows N held, x = −H⁻¹(c + Nλ), λ = −S⁻¹(b_N + MᵀL⁻¹c).
  for (int i : initial) {
    if (i < 0 || i >= mi || is_active[static_cast<std::size_t>(i)]) continue;
    const VectorXd m_a = L.solve(row_of(i));
    if (!independent(m_a, projection, r, normal)) continue;
    append(m_a, projection, normal);
    active.push_back(i);
    is_active[static_cast<std::size_t>(i)] = true;
  }
  // The minimum and multipliers with the active rows held, from R afresh (not the updates'
  // sums): the start, and the solution's last polish.
  auto held_minimum = [&]() {
    VectorXd b(k);
    if (me) b.head(me) = b_eq;
    for (std::size_t a = 0; a < active.size(); ++a) b(me + static_cast<Index>(a)) = b_in(active[a]);
    lambda = k ? VectorXd(-schur_solve(b + M.leftCols(k).transpose() * free_c)) : VectorXd(0);
  };
  VectorXd x;
  for (;;) {
    held_minimum();
    Index worst = -1;
    double most = 0.0;
    for (std::size_t a = 0; a < active.size(); ++a) {
      const double mu = lambda(me + static_cast<Index>(a));
      if (mu < most) {
        most = mu;
        worst = static_cast<Index>(a);
      }
    }
    if (worst < 0) break;
    is_active[static_cast<std::size_t>(active[worst])] = false;
    active.erase(active.begin() + worst);
    remove_column(me + worst);
  }
  x = -L.transpose().solve(free_c + M.leftCols(k) * lambda);
  if (!x.allFinite() || !lambda.allFinite()) return out;
  // Each row joins at most a few times: a bound on the work, not a tolerance.
  const int max_iterations = std::max<int>(MAX_ITERATIONS, static_cast<int>(10 * (n + mi)));
  VectorXd violations(mi);
  bool polished = false;
  for (int iteration = 0; iteration < max_iterations; ++iteration) {
    out.iterations = iteration;
    // The most violated inequality.
    violations.noalias() = A_in * x;
    violations -= b_in;
    int p = -1;
    double worst = primal_tolerance;
    for (Index j = 0; j < mi; ++j) {
      if (!is_active[static_cast<std::size_t>(j)] && violations(j) > worst) {
        worst = violations(j);
        p = static_cast<int>(j);
      }
    }
    if (p < 0 && !polished) {
      // The active set is final: x and the multipliers once more from the factors, then the
      // rows checked again.
      held_minimum();
      x = -L.transpose().solve(free_c + M.leftCols(k) * lambda);
      lambda.tail(k - me) = lambda.tail(k - me).cwiseMax(0.0);  // round-off below 0
      polished = true;
      continue;
    }
    if (p < 0) {
      // A solution must hold the equalities (a rank-deficient A_eq breaks the solves).
      const double scale = 1.0 + (me ? b_eq.cwiseAbs().maxCoeff() : 0.0);
      if (me && (A_eq * x - b_eq).cwiseAbs().maxCoeff() > 1e-8 * scale) return out;
      out.solved = true;
      out.x = x;
      out.eq_multipliers = lambda.head(me);
      for (std::size_t a = 0; a < active.size(); ++a)
        out.ineq_multipliers(active[a]) = std::max(0.0, lambda(me + static_cast<Index>(a)));
      return out;
    }
    polished = false;
    double mu_p = 0.0;
    const VectorXd a_p = row_of(p);
    const VectorXd m_a = L.solve(a_p);  // L⁻¹ a_p
    // Raise μ_p until row p holds with equality, dropping active rows whose multiplier
    // reaches zero on the way.
    for (Index inner = 0; inner <= n + mi; ++inner) {
      // z = H⁻¹ a_p − H⁻¹ N r = L⁻ᵀ(m_a − M r): along μ_p = t, x moves by −t z, the active
      // multipliers by −t r. Row p is independent of the active rows when its curvature
      // along their null space is a fair share of its curvature alone; otherwise only the
      // multipliers move (and a row is dropped), as z = 0 in exact arithmetic.
      independent(m_a, projection, r, normal);
      const VectorXd z = L.transpose().solve(normal);
      const double curvature = a_p.dot(z);
      const double slack = a_p.dot(x) - b_in(p);
      const bool primal = k < n && curvature > DEPENDENT_SHARE * m_a.squaredNorm();
      double partial = std::numeric_limits<double>::infinity();
      int blocking = -1;
      for (std::size_t a = 0; a < active.size(); ++a) {
        const double rate = r(me + static_cast<Index>(a));
        if (rate > ZERO_TOLERANCE && lambda(me + static_cast<Index>(a)) / rate < partial) {
          partial = lambda(me + static_cast<Index>(a)) / rate;
          blocking = static_cast<int>(a);
        }
      }
      const double full = primal ? slack / curvature : std::numeric_limits<double>::infinity();
      const double t = std::min(partial, full);
      if (!std::isfinite(t)) return out;  // row p cannot be satisfied: inconsistent constraints
      if (primal) x -= t * z;
      if (k) lambda -= t * r;
      mu_p += t;
      if (primal && full <= partial) {
        append(m_a, projection, normal);
        active.push_back(p);
        is_active[static_cast<std::size_t>(p)] = true;
        lambda.conservativeResize(k);
        lambda(k - 1) = mu_p;
        break;
      }
      // Drop the blocking row and go on raising μ_p.
      const Index dropped = me + blocking;
      is_active[static_cast<std::size_t>(active[blocking])] = false;
      active.erase(active.begin() + blocking);
      remove_column(dropped);
      for (Index a = dropped; a < k; ++a) lambda(a) = lambda(a + 1);
      lambda.conservativeResize(k);
    }
    if (!x.allFinite()) return out;
  }
  return out;
}

// The SQP's QP: the problem above with simple bounds lower <= x <= upper (±inf: none), each
// finite bound one more inequality row. The bounds' multipliers w (w_i >= 0 at an upper bound,
// <= 0 at a lower one) join the stationarity condition as in mpm_ros.core.qp.
struct BoundedQpResult {
  bool solved = false;
  Eigen::VectorXd x, eq_multipliers, ineq_multipliers, bound_multipliers;
  int iterations = 0;
};

// Rows and bounds thought active (e.g. at a nearby QP's solution): a warm start. Inequality
// rows by index, bounds by variable (upper: x_j = upper_j, lower: x_j = lower_j).
struct ActiveSet {
  std::vector<int> rows, upper, lower;
};

inline BoundedQpResult solve_bounded_qp(const Eigen::MatrixXd& H, const Eigen::VectorXd& c,
                                        const Eigen::MatrixXd& A_eq, const Eigen::VectorXd& b_eq,
                                        const Eigen::MatrixXd& A_in, const Eigen::VectorXd& b_in,
                                        const Eigen::VectorXd& lower,
                                        const Eigen::VectorXd& upper,
                                        const ActiveSet& initial = {},
                                        double primal_tolerance = PRIMAL_TOLERANCE) {
  const Eigen::Index n = c.size(), mi = b_in.size();
  BoundedQpResult out;
  std::vector<Eigen::Index> upper_rows, lower_rows;
  std::vector<int> upper_at(static_cast<std::size_t>(n), -1), lower_at(static_cast<std::size_t>(n), -1);
  for (Eigen::Index j = 0; j < n; ++j) {
    if (!(lower(j) <= upper(j))) return out;  // an empty box (or NaN)
    if (std::isfinite(upper(j))) {
      upper_at[static_cast<std::size_t>(j)] = static_cast<int>(mi + upper_rows.size());
      upper_rows.push_back(j);
    }
  }
  for (Eigen::Index j = 0; j < n; ++j) {
    if (std::isfinite(lower(j))) {
      lower_at[static_cast<std::size_t>(j)] =
          static_cast<int>(mi + upper_rows.size() + lower_rows.size());
      lower_rows.push_back(j);
    }
  }
  // The warm start's rows in the stacked order.
  std::vector<int> start;
  for (int i : initial.rows)
    if (i >= 0 && i < mi) start.push_back(i);
  for (int j : initial.upper)
    if (j >= 0 && j < n && upper_at[static_cast<std::size_t>(j)] >= 0)
      start.push_back(upper_at[static_cast<std::size_t>(j)]);
  for (int j : initial.lower)
    if (j >= 0 && j < n && lower_at[static_cast<std::size_t>(j)] >= 0)
      start.push_back(lower_at[static_cast<std::size_t>(j)]);
  const Eigen::Index rows = mi + static_cast<Eigen::Index>(upper_rows.size() + lower_rows.size());
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(rows, n);
  Eigen::VectorXd b(rows);
  A.topRows(mi) = A_in;
  b.head(mi) = b_in;
  Eigen::Index r = mi;
  for (Eigen::Index j : upper_rows) {
    A(r, j) = 1.0;
    b(r++) = upper(j);
  }
  for (Eigen::Index j : lower_rows) {
    A(r, j) = -1.0;
    b(r++) = -lower(j);
  }
  const DualQpResult qp = solve_dual_qp(H, c, A_eq, b_eq, A, b, start, primal_tolerance);
  out.iterations = qp.iterations;
  if (!qp.solved) return out;
  out.solved = true;
  out.x = qp.x;
  out.eq_multipliers = qp.eq_multipliers;
  out.ineq_multipliers = qp.ineq_multipliers.head(mi);
  out.bound_multipliers = Eigen::VectorXd::Zero(n);
  r = mi;
  // An active bound holds exactly, not to round-off (as DAQP's, whose bounds are its own): a
  // joint stepped onto its limit is at the limit, which the feet projection then holds.
  for (Eigen::Index j : upper_rows) {
    const double mu = qp.ineq_multipliers(r++);
    out.bound_multipliers(j) += mu;
    if (mu > 0.0) out.x(j) = upper(j);
  }
  for (Eigen::Index j : lower_rows) {
    const double mu = qp.ineq_multipliers(r++);
    out.bound_multipliers(j) -= mu;
    if (mu > 0.0) out.x(j) = lower(j);
  }
  return out;
}

}  // namespace mpm_native
