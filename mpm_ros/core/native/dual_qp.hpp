// A dense dual active-set QP solver (Goldfarb & Idnani, Math. Programming 27, 1983) for the
// small strictly convex QPs of the static-torque cost (the feet wrench distribution: 12
// variables, 6 equalities, 34 inequalities).
//
//     minimize  ½ xᵀ H x + cᵀ x   subject to  A_eq x = b_eq,  A_in x <= b_in      (H ≻ 0)
//
// Multipliers in the sign convention of mpm_ros.core.qp: H x + c + A_eqᵀ ν + A_inᵀ μ = 0,
// μ >= 0. The method starts from the equality-constrained minimum and adds the most violated
// inequality at a time, dropping the active ones whose multiplier would turn negative; every
// iterate is dual feasible, so the first primal-feasible one is optimal. The active set is
// small (<= n), so each step solves its KKT system afresh rather than updating a factorization.
#pragma once

#include <Eigen/Dense>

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
// primal tolerance, so that both solvers stop on the same active sets), a direction is zero
// below ZERO_TOLERANCE.
inline constexpr double PRIMAL_TOLERANCE = 1e-6;
inline constexpr double ZERO_TOLERANCE = 1e-12;
inline constexpr int MAX_ITERATIONS = 200;
inline constexpr double DEPENDENT_SHARE = 1e-10;

inline DualQpResult solve_dual_qp(const Eigen::MatrixXd& H, const Eigen::VectorXd& c,
                                  const Eigen::MatrixXd& A_eq, const Eigen::VectorXd& b_eq,
                                  const Eigen::MatrixXd& A_in, const Eigen::VectorXd& b_in) {
  using Eigen::MatrixXd;
  using Eigen::VectorXd;
  const int n = static_cast<int>(c.size());
  const int me = static_cast<int>(b_eq.size());
  const int mi = static_cast<int>(b_in.size());
  DualQpResult out;
  out.ineq_multipliers = VectorXd::Zero(mi);
  out.eq_multipliers = VectorXd::Zero(me);
  // The active set: the equalities always, then inequality rows (indices into A_in).
  std::vector<int> active;
  VectorXd active_mu;  // multipliers of the active inequalities, in the order of `active`
  auto normals = [&](int extra) {
    MatrixXd N(n, me + static_cast<int>(active.size()) + extra);
    if (me) N.leftCols(me) = A_eq.transpose();
    for (std::size_t k = 0; k < active.size(); ++k) N.col(me + k) = A_in.row(active[k]).transpose();
    return N;
  };
  // KKT solve [H N; Nᵀ 0] [z; r] = [rhs_x; rhs_c].
  auto kkt_solve = [&](const MatrixXd& N, const VectorXd& rhs_x, const VectorXd& rhs_c,
                       VectorXd& z, VectorXd& r) {
    const int k = static_cast<int>(N.cols());
    MatrixXd K = MatrixXd::Zero(n + k, n + k);
    K.topLeftCorner(n, n) = H;
    K.topRightCorner(n, k) = N;
    K.bottomLeftCorner(k, n) = N.transpose();
    VectorXd rhs(n + k);
    rhs << rhs_x, rhs_c;
    Eigen::FullPivLU<MatrixXd> lu(K);
    VectorXd sol = lu.solve(rhs);
    z = sol.head(n);
    r = sol.tail(k);
  };
  const Eigen::LLT<MatrixXd> h_llt(H);
  if (h_llt.info() != Eigen::Success) return out;
  // The equality-constrained minimum: H x + A_eqᵀ ν = −c, A_eq x = b_eq.
  VectorXd x, nu;
  {
    MatrixXd N = normals(0);
    kkt_solve(N, -c, b_eq, x, nu);
  }
  if (!x.allFinite() || !nu.allFinite()) return out;
  for (int iteration = 0; iteration < MAX_ITERATIONS; ++iteration) {
    out.iterations = iteration;
    // The most violated inequality.
    int p = -1;
    double worst = PRIMAL_TOLERANCE;
    for (int j = 0; j < mi; ++j) {
      const double violation = A_in.row(j).dot(x) - b_in(j);
      if (violation > worst) {
        bool is_active = false;
        for (int a : active) is_active = is_active || a == j;
        if (!is_active) {
          worst = violation;
          p = j;
        }
      }
    }
    if (p < 0) {
      // A solution must hold the equalities (a rank-deficient active set breaks the solves).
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
    const double alone = a_p.dot(h_llt.solve(a_p));
    // Raise μ_p until row p holds with equality, dropping active rows whose multiplier
    // reaches zero on the way.
    for (int inner = 0; inner <= n + mi; ++inner) {
      MatrixXd N = normals(0);
      VectorXd z, r;
      kkt_solve(N, a_p, VectorXd::Zero(N.cols()), z, r);
      // Along μ_p = t: x moves by −t z, the active multipliers by −t r.
      const double curvature = a_p.dot(z);
      const double slack = a_p.dot(x) - b_in(p);
      double partial = std::numeric_limits<double>::infinity();
      int blocking = -1;
      for (std::size_t k = 0; k < active.size(); ++k) {
        const double rate = r(me + static_cast<int>(k));
        if (rate > ZERO_TOLERANCE && active_mu(k) / rate < partial) {
          partial = active_mu(k) / rate;
          blocking = static_cast<int>(k);
        }
      }
      // Row p is independent of the active rows when its curvature along the active rows'
      // null space is a fair share of its curvature alone (a_pᵀH⁻¹a_p); otherwise only the
      // multipliers move (and a row is dropped), as z = 0 in exact arithmetic.
      const bool primal = curvature > DEPENDENT_SHARE * alone;
      const double full = primal ? slack / curvature : std::numeric_limits<double>::infinity();
      const double t = std::min(partial, full);
      if (!std::isfinite(t)) return out;  // row p cannot be satisfied: inconsistent constraints
      if (primal) x -= t * z;
      if (me) nu -= t * r.head(me);
      for (std::size_t k = 0; k < active.size(); ++k) active_mu(k) -= t * r(me + static_cast<int>(k));
      mu_p += t;
      if (primal && full <= partial) {
        active.push_back(p);
        active_mu.conservativeResize(static_cast<Eigen::Index>(active.size()));
        active_mu(active_mu.size() - 1) = mu_p;
        break;
      }
      // Drop the blocking row and go on raising μ_p.
      active.erase(active.begin() + blocking);
      VectorXd kept(active_mu.size() - 1);
      for (Eigen::Index k = 0, j = 0; k < active_mu.size(); ++k)
        if (k != blocking) kept(j++) = active_mu(k);
      active_mu = kept;
    }
    if (!x.allFinite()) return out;
  }
  return out;
}

}  // namespace mpm_native
