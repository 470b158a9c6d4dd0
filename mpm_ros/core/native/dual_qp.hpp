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
// factor H = L Lᵀ computed once: with M = L⁻¹N and S = MᵀM, the direction of row p is
// z = H⁻¹(a_p − N r), r = S⁻¹ NᵀH⁻¹ a_p. The active set stays linearly independent (a row
// dependent on it moves only the multipliers and drops a row), so S stays definite.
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
                                  const Eigen::MatrixXd& A_in, const Eigen::VectorXd& b_in) {
  using Eigen::MatrixXd;
  using Eigen::VectorXd;
  const Eigen::Index n = c.size(), me = b_eq.size(), mi = b_in.size();
  DualQpResult out;
  out.ineq_multipliers = VectorXd::Zero(mi);
  out.eq_multipliers = VectorXd::Zero(me);
  const Eigen::LLT<MatrixXd> llt(H);
  if (llt.info() != Eigen::Success || !c.allFinite() || !b_in.allFinite()) return out;
  const auto L = llt.matrixL();
  // The active rows: the equalities always, then inequality rows (indices into A_in).
  std::vector<int> active;
  std::vector<bool> is_active(static_cast<std::size_t>(mi), false);
  VectorXd active_mu;  // multipliers of the active inequalities, in the order of `active`
  MatrixXd M;          // L⁻¹ N, one column per active row
  auto rebuild = [&]() {
    MatrixXd N(n, me + static_cast<Eigen::Index>(active.size()));
    if (me) N.leftCols(me) = A_eq.transpose();
    for (std::size_t k = 0; k < active.size(); ++k)
      N.col(me + static_cast<Eigen::Index>(k)) = A_in.row(active[k]).transpose();
    M = L.solve(N);
  };
  // The minimum with the active rows held (N x = b): x = H⁻¹(N r' − c) with S r' = b + NᵀH⁻¹c.
  VectorXd x = llt.solve(-c);
  VectorXd nu = VectorXd::Zero(me);
  rebuild();
  if (me) {
    const MatrixXd S = M.transpose() * M;
    const Eigen::LDLT<MatrixXd> schur(S);
    // N x_free + N H⁻¹N (−ν) = b_eq  →  ν = −S⁻¹(b_eq − A_eq x_free).
    nu = -schur.solve(b_eq - A_eq * x);
    x -= llt.solve(A_eq.transpose() * nu);
  }
  if (!x.allFinite() || !nu.allFinite()) return out;
  for (int iteration = 0; iteration < MAX_ITERATIONS; ++iteration) {
    out.iterations = iteration;
    // The most violated inequality.
    int p = -1;
    double worst = PRIMAL_TOLERANCE;
    for (Eigen::Index j = 0; j < mi; ++j) {
      if (is_active[static_cast<std::size_t>(j)]) continue;
      const double violation = A_in.row(j).dot(x) - b_in(j);
      if (violation > worst) {
        worst = violation;
        p = static_cast<int>(j);
      }
    }
    if (p < 0) {
      // A solution must hold the equalities (a rank-deficient A_eq breaks the solves).
      const double scale = 1.0 + (me ? b_eq.cwiseAbs().maxCoeff() : 0.0);
      if (me && (A_eq * x - b_eq).cwiseAbs().maxCoeff() > 1e-8 * scale) return out;
      out.solved = true;
      out.x = x;
      out.eq_multipliers = nu;
      for (std::size_t k = 0; k < active.size(); ++k) out.ineq_multipliers(active[k]) = active_mu(k);
      return out;
    }
    double mu_p = 0.0;
    const VectorXd a_p = A_in.row(p).transpose();
    const VectorXd h_a = llt.solve(a_p);  // H⁻¹ a_p
    const double alone = a_p.dot(h_a);
    const VectorXd m_a = L.solve(a_p);     // L⁻¹ a_p
    // Raise μ_p until row p holds with equality, dropping active rows whose multiplier
    // reaches zero on the way.
    for (Eigen::Index inner = 0; inner <= n + mi; ++inner) {
      // r = S⁻¹ Mᵀ m_a, z = H⁻¹ a_p − H⁻¹ N r = L⁻ᵀ(m_a − M r).
      VectorXd r = VectorXd::Zero(M.cols());
      VectorXd z = h_a;
      if (M.cols()) {
        const Eigen::LDLT<MatrixXd> schur(M.transpose() * M);
        r = schur.solve(M.transpose() * m_a);
        z = L.transpose().solve(m_a - M * r);
      }
      // Along μ_p = t: x moves by −t z, the active multipliers by −t r.
      const double curvature = a_p.dot(z);
      const double slack = a_p.dot(x) - b_in(p);
      double partial = std::numeric_limits<double>::infinity();
      int blocking = -1;
      for (std::size_t k = 0; k < active.size(); ++k) {
        const double rate = r(me + static_cast<Eigen::Index>(k));
        if (rate > ZERO_TOLERANCE && active_mu(k) / rate < partial) {
          partial = active_mu(k) / rate;
          blocking = static_cast<int>(k);
        }
      }
      // Row p is independent of the active rows when its curvature along their null space
      // is a fair share of its curvature alone; otherwise only the multipliers move (and a
      // row is dropped), as z = 0 in exact arithmetic.
      const bool primal = curvature > DEPENDENT_SHARE * alone;
      const double full = primal ? slack / curvature : std::numeric_limits<double>::infinity();
      const double t = std::min(partial, full);
      if (!std::isfinite(t)) return out;  // row p cannot be satisfied: inconsistent constraints
      if (primal) x -= t * z;
      if (me) nu -= t * r.head(me);
      for (std::size_t k = 0; k < active.size(); ++k)
        active_mu(k) -= t * r(me + static_cast<Eigen::Index>(k));
      mu_p += t;
      if (primal && full <= partial) {
        active.push_back(p);
        is_active[static_cast<std::size_t>(p)] = true;
        active_mu.conservativeResize(static_cast<Eigen::Index>(active.size()));
        active_mu(active_mu.size() - 1) = mu_p;
        M.conservativeResize(Eigen::NoChange, M.cols() + 1);
        M.col(M.cols() - 1) = m_a;
        break;
      }
      // Drop the blocking row and go on raising μ_p.
      is_active[static_cast<std::size_t>(active[blocking])] = false;
      active.erase(active.begin() + blocking);
      VectorXd kept(active_mu.size() - 1);
      for (Eigen::Index k = 0, j = 0; k < active_mu.size(); ++k)
        if (k != blocking) kept(j++) = active_mu(k);
      active_mu = kept;
      rebuild();
    }
    if (!x.allFinite()) return out;
  }
  return out;
}

}  // namespace mpm_native
