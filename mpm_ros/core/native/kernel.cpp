// The posture problem's inner loop in C++: what mpm_ros.core.problem.PostureProblem evaluates at
// every trial point and linearizes at every iterate, computed from the very pinocchio Model and
// GeometryModel objects the Python terms use (passed through pinocchio's Boost.Python bindings).
//
// It is a second implementation of the Python terms in mpm_ros/core/terms/ (the reference):
// the kinematics of one q (mpm_ros/core/kinematics.py), the static-torque cost with its feet
// wrench QP (static_torque.py), the feet equalities and their projection (feet.py), the support
// polygon (support_polygon.py), the collision pairs, their witness and probed pieces
// (collisions.py) and the closeness term (nominal.py). test/test_native.py compares every value,
// gradient and row with the reference. Everything that is set up once (which pairs, bounding
// spheres, the contact rows, the polygon's edges) is computed by the Python terms and handed
// over, so each idea has one implementation of its set-up.
//
// Units: metres, radians, newtons; the cost in the problem's scaled units (divided by the cost
// scale) where the Python problem uses them.

#include <pinocchio/multibody.hpp>
#include <pinocchio/geometry.hpp>
#include <pinocchio/spatial.hpp>
#include <pinocchio/algorithm/center-of-mass.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/geometry.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/rnea-derivatives.hpp>
#include <pinocchio/collision/distance.hpp>

#include <boost/python.hpp>
#include <boost/python/tuple.hpp>
#include <eigenpy/eigenpy.hpp>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "dual_qp.hpp"
#include "sqp.hpp"

namespace bp = boost::python;

namespace mpm_native {

using Eigen::Index;
using Eigen::MatrixXd;
using Eigen::Matrix3d;
using Eigen::Vector3d;
using Eigen::VectorXd;
using Eigen::VectorXi;
using MatrixX3d = Eigen::Matrix<double, Eigen::Dynamic, 3>;
using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using pinocchio::Data;
using pinocchio::GeometryData;
using pinocchio::GeometryModel;
using pinocchio::Model;
using pinocchio::SE3;

constexpr int BASE_NV = 6;
constexpr int SPATIAL = 6;
constexpr double ACTIVE_MULTIPLIER = 1e-9;  // static_torque.ACTIVE_MULTIPLIER
constexpr double REGULARIZATION = 1e-9;     // static_torque.REGULARIZATION
constexpr double PROJECTION_TOLERANCE = 1e-10;  // feet.PROJECTION_TOLERANCE
constexpr int PROJECTION_ITERATIONS = 30;       // feet.PROJECTION_ITERATIONS
constexpr double PROJECTION_STEP = 0.5;         // feet.PROJECTION_STEP
constexpr double SAME_POINT_M = 1e-4;           // collisions.SAME_POINT_M
constexpr double CULLING_SLACK = 1e-6;  // m: beyond GJK's tolerance (1e-7 m) of a last distance

enum CostMode { CONTACT = 0, UNCONSTRAINED_WRENCH = 1, GRAVITY = 2 };

// The smooth pieces of pair distances (collisions.Pieces): per piece, its pair, slot, points
// in the two geometries' frames and the normal in the first's.
struct Pieces {
  VectorXi pairs, slots;
  MatrixX3d points_a, points_b, normals_a;
  Index size() const { return pairs.size(); }
  void resize(Index n) {
    pairs.resize(n);
    slots.resize(n);
    points_a.resize(n, 3);
    points_b.resize(n, 3);
    normals_a.resize(n, 3);
  }
};

// Where the kernel's time goes, for mpm-speed's per-iteration table: accumulated wall time and
// calls per part (a steady_clock read costs ~20 ns, against parts of microseconds).
// SQP_QP, SQP_LOOP and SQP_PROBLEM: the SQP loop's QPs, the whole loop (sqp.hpp) and the
// problem's parts above within it.
enum Part { KINEMATICS, TORQUES, WRENCH_QP, DISTANCES, PROBES, TORQUE_DERIVATIVES, ROWS,
            FEET_COM, PROJECTION, SQP_QP, SQP_LOOP, SQP_PROBLEM, PART_COUNT };
constexpr std::array<const char*, PART_COUNT> PART_NAMES{
    "kinematics", "torques", "wrench_qp", "distances", "probes", "torque_derivatives", "rows",
    "feet_com", "projection", "sqp_qp", "sqp_loop", "sqp_problem"};
// The problem's parts (WRENCH_QP is within TORQUES).
constexpr std::array<Part, 8> PROBLEM_PARTS{KINEMATICS, TORQUES, DISTANCES, PROBES,
                                            TORQUE_DERIVATIVES, ROWS, FEET_COM, PROJECTION};

struct Timers {
  std::array<double, PART_COUNT> seconds{};
  std::array<long, PART_COUNT> calls{};
};

class Scope {
 public:
  Scope(Timers& timers, Part part)
      : timers_(timers), part_(part), start_(std::chrono::steady_clock::now()) {}
  ~Scope() {
    timers_.seconds[part_] +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
    timers_.calls[part_] += 1;
  }

 private:
  Timers& timers_;
  Part part_;
  std::chrono::steady_clock::time_point start_;
};

// The static torques at one q (static_torque.TorqueState).
struct TorqueState {
  VectorXd torques, wrenches, nu;
  VectorXi active;
  double slack = 0.0, value = 0.0;
};

// Values at one q (linearization.Evaluation with native.NativeState): the scaled cost, the
// feet errors h, the groups (COM edges, then the near pairs: margin − d), the torque state
// and the near pairs with their distances and witness pieces.
struct PointValues {
  VectorXd x;
  double cost = 0.0;
  VectorXd eq, groups;
  TorqueState torque;
  VectorXi pairs;
  VectorXd distances;
  Pieces witnesses;
  // As the Evaluation's cached properties: ‖h‖₁ + Σ max(g, 0), ‖h‖∞, max(0, max g), finite.
  double violation() const {
    return eq.cwiseAbs().sum() + groups.cwiseMax(0.0).sum();
  }
  double eq_violation() const { return eq.size() ? eq.cwiseAbs().maxCoeff() : 0.0; }
  double ineq_violation() const {
    return groups.size() ? std::max(0.0, groups.maxCoeff()) : 0.0;
  }
  bool finite() const { return std::isfinite(cost) && eq.allFinite() && groups.allFinite(); }
};

// First derivatives at one point (PostureKernel::derivatives): the cost's gradient (scaled),
// the Gauss–Newton model when asked for, J_h, the COM rows and the pieces' rows.
struct Derivatives {
  VectorXd gradient;
  MatrixXd model;  // empty without curvature
  MatrixXd eq_jacobian, com_jacobian, piece_jacobian;
  VectorXd com_values, piece_values;
};

class PostureKernel {
 public:
  // ``config`` holds what the Python terms set up (mpm_ros.core.native.kernel_config): the
  // feet, the contact rows, the pairs and their culling data, the polygon, the closeness term,
  // the cost scale and the joint bounds.
  PostureKernel(const Model& model, const GeometryModel& geom_model,
                const GeometryData& geom_data, const bp::dict& config)
      : model_(model),
        geom_model_(geom_model),
        data_(model),
        geom_data_(geom_data) {
    auto matrix = [&](const char* key) { return MatrixXd(bp::extract<MatrixXd>(config[key])); };
    auto vector = [&](const char* key) { return VectorXd(bp::extract<VectorXd>(config[key])); };
    auto number = [&](const char* key) { return double(bp::extract<double>(config[key])); };
    mode_ = static_cast<CostMode>(int(bp::extract<int>(config["mode"])));
    contact_rows_ = matrix("contact_rows");
    contact_offsets_ = vector("contact_offsets");
    infeasibility_price_ = number("infeasibility_price");
    pair_radii_ = vector("pair_radii");
    deepest_ = vector("deepest");
    geom_centers_ = matrix("geom_centers");
    geom_radii_ = vector("geom_radii");
    support_masks_ = matrix("support_masks");
    margin_ = number("margin");
    activation_distance_ = number("activation_distance");
    probe_band_ = number("probe_band");
    com_normals_ = matrix("com_normals");
    com_offsets_ = vector("com_offsets");
    com_margin_ = number("com_margin");
    nominal_joints_ = vector("nominal_joints");
    nominal_weight_ = number("nominal_weight");
    cost_scale_ = number("cost_scale");
    lower_ = vector("lower");
    upper_ = vector("upper");
    const bp::list foot_frames = bp::extract<bp::list>(config["foot_frames"]);
    const bp::list foot_targets = bp::extract<bp::list>(config["foot_targets"]);
    for (Index k = 0; k < bp::len(foot_frames); ++k) {
      feet_.push_back(bp::extract<pinocchio::FrameIndex>(foot_frames[k]));
      targets_.push_back(bp::extract<SE3>(foot_targets[k]));
    }
    const MatrixXd pairs = matrix("pairs"), pair_joints = matrix("pair_joints");
    const VectorXd ground_pairs = vector("ground_pairs");
    const Index n_pairs = pairs.rows();
    first_.resize(n_pairs);
    second_.resize(n_pairs);
    joint_a_.resize(n_pairs);
    joint_b_.resize(n_pairs);
    ground_.resize(n_pairs);
    for (Index k = 0; k < n_pairs; ++k) {
      first_[k] = static_cast<int>(pairs(k, 0));
      second_[k] = static_cast<int>(pairs(k, 1));
      joint_a_[k] = static_cast<int>(pair_joints(k, 0));
      joint_b_[k] = static_cast<int>(pair_joints(k, 1));
      ground_[k] = ground_pairs(k) != 0.0;
    }
    centred_ = (geom_centers_.array() == 0.0).all();
    geom_reach_ = geom_centers_.rowwise().norm() + geom_radii_;
    queried_distance_.assign(static_cast<std::size_t>(n_pairs),
                             std::numeric_limits<double>::quiet_NaN());
    queried_first_.assign(static_cast<std::size_t>(n_pairs), SE3::Identity());
    queried_second_.assign(static_cast<std::size_t>(n_pairs), SE3::Identity());
    const MatrixXd tilts = matrix("tilts");
    for (Index k = 0; k < tilts.rows() / 3; ++k) tilts_.push_back(tilts.middleRows(3 * k, 3));
    for (pinocchio::FrameIndex f : feet_) {
      foot_parent_.push_back(model_.frames[f].parentJoint);
      foot_in_joint_.push_back(model_.frames[f].placement);
    }
  }

  // -- kinematics -------------------------------------------------------------------------

  // Joint Jacobians, frame and geometry placements and the COM (with its Jacobian) at q, in
  // data_ and geom_data_ (kinematics.KinematicsModel.at with derivatives).
  void invalidate() { queried_.resize(0); }

  void kinematics(const VectorXd& q) {
    Scope scope(timers_, KINEMATICS);
    pinocchio::computeJointJacobians(model_, data_, q);
    pinocchio::updateFramePlacements(model_, data_);
    pinocchio::updateGeometryPlacements(model_, data_, geom_model_, geom_data_);
    com_jacobian_ = pinocchio::jacobianCenterOfMass(model_, data_, q);
    com_ = data_.com[0];
    queried_ = q;
  }

  MatrixXd foot_jacobians() {
    MatrixXd jc(SPATIAL * feet_.size(), model_.nv);
    for (std::size_t k = 0; k < feet_.size(); ++k) {
      pinocchio::Data::Matrix6x J = pinocchio::Data::Matrix6x::Zero(6, model_.nv);
      pinocchio::getFrameJacobian(model_, data_, feet_[k], pinocchio::LOCAL, J);
      jc.middleRows(SPATIAL * k, SPATIAL) = J;
    }
    return jc;
  }

  // -- the static-torque cost (static_torque.py) -------------------------------------------

  TorqueState torque_state(const VectorXd& q, const MatrixXd& jc) {
    Scope scope(timers_, TORQUES);
    TorqueState out;
    const VectorXd gravity = pinocchio::computeGeneralizedGravity(model_, data_, q);
    if (mode_ == GRAVITY) {
      out.torques = gravity.tail(model_.nv - BASE_NV);
      out.value = out.torques.squaredNorm();
      out.active.resize(0);
      return out;
    }
    const MatrixXd jb = jc.leftCols(BASE_NV);
    const MatrixXd ja = jc.rightCols(model_.nv - BASE_NV);
    const VectorXd ga = gravity.tail(model_.nv - BASE_NV);
    const VectorXd gb = gravity.head(BASE_NV);
    equilibrium_least_squares(ga, gb, jb, ja, out.wrenches, out.nu);
    double slack_squares = 0.0;
    out.active.resize(0);
    if (mode_ == CONTACT &&
        !((contact_rows_ * out.wrenches).array() <= contact_offsets_.array()).all()) {
      wrench_qp(ga, gb, jb, ja, out, slack_squares);
    }
    out.torques = ga - ja.transpose() * out.wrenches;
    out.value = out.torques.squaredNorm() + infeasibility_price_ * slack_squares;
    return out;
  }

  // λ minimizing ‖g_a − J_aᵀλ‖² under J_bᵀλ = g_b, and ν (static_torque._equilibrium_least_squares).
  static void equilibrium_least_squares(const VectorXd& ga, const VectorXd& gb,
                                        const MatrixXd& jb, const MatrixXd& ja,
                                        VectorXd& wrenches, VectorXd& nu) {
    const Index n = jb.rows();
    MatrixXd kkt = MatrixXd::Zero(n + BASE_NV, n + BASE_NV);
    kkt.topLeftCorner(n, n) = 2.0 * ja * ja.transpose();
    kkt.topRightCorner(n, BASE_NV) = -jb;
    kkt.bottomLeftCorner(BASE_NV, n) = jb.transpose();
    VectorXd rhs(n + BASE_NV);
    rhs << 2.0 * ja * ga, gb;
    Eigen::PartialPivLU<MatrixXd> lu(kkt);
    VectorXd solution = lu.solve(rhs);
    if (!solution.allFinite() || std::abs(lu.determinant()) == 0.0)
      solution = kkt.completeOrthogonalDecomposition().solve(rhs);
    wrenches = solution.head(n);
    nu = solution.tail(BASE_NV);
  }

  // The contact-wrench QP, elastic when its rows cannot all hold (static_torque._wrench_qp).
  void wrench_qp(const VectorXd& ga, const VectorXd& gb, const MatrixXd& jb, const MatrixXd& ja,
                 TorqueState& out, double& slack_squares) {
    Scope scope(timers_, WRENCH_QP);
    const Index n = ja.rows();
    MatrixXd hessian = 2.0 * ja * ja.transpose();
    hessian.diagonal().array() += REGULARIZATION * std::max(1.0, hessian.trace() / n);
    const VectorXd linear = -2.0 * ja * ga;
    DualQpResult qp = solve_dual_qp(hessian, linear, jb.transpose(), gb, contact_rows_,
                                    contact_offsets_);
    if (qp.solved) {
      out.wrenches = qp.x;
      // The term's ν enters its KKT system as −J_b ν (static_torque's least squares).
      out.nu = -qp.eq_multipliers;
      std::vector<int> active;
      for (Index j = 0; j < qp.ineq_multipliers.size(); ++j)
        if (qp.ineq_multipliers(j) > ACTIVE_MULTIPLIER) active.push_back(static_cast<int>(j));
      out.active = Eigen::Map<VectorXi>(active.data(), static_cast<Index>(active.size()));
      return;
    }
    // Elastic: a slack t_j >= 0 per row, priced infeasibility_price · ‖t‖².
    const Index m = contact_offsets_.size();
    const Index size = n + m;
    MatrixXd P = MatrixXd::Zero(size, size);
    P.topLeftCorner(n, n) = hessian;
    P.bottomRightCorner(m, m) = 2.0 * infeasibility_price_ * MatrixXd::Identity(m, m);
    VectorXd c = VectorXd::Zero(size);
    c.head(n) = linear;
    MatrixXd A_eq = MatrixXd::Zero(BASE_NV, size);
    A_eq.leftCols(n) = jb.transpose();
    MatrixXd A_in = MatrixXd::Zero(2 * m, size);
    A_in.topLeftCorner(m, n) = contact_rows_;
    A_in.topRightCorner(m, m) = -MatrixXd::Identity(m, m);
    A_in.bottomRightCorner(m, m) = -MatrixXd::Identity(m, m);  // t >= 0
    VectorXd b_in = VectorXd::Zero(2 * m);
    b_in.head(m) = contact_offsets_;
    DualQpResult soft = solve_dual_qp(P, c, A_eq, gb, A_in, b_in);
    if (!soft.solved) {
      out.wrenches = VectorXd::Constant(n, std::numeric_limits<double>::quiet_NaN());
      out.nu = VectorXd::Constant(BASE_NV, std::numeric_limits<double>::quiet_NaN());
      out.active.resize(0);
      out.slack = std::numeric_limits<double>::infinity();
      slack_squares = std::numeric_limits<double>::infinity();
      return;
    }
    out.wrenches = soft.x.head(n);
    out.nu = -soft.eq_multipliers;
    std::vector<int> active;
    for (Index j = 0; j < m; ++j)
      if (soft.ineq_multipliers(j) > ACTIVE_MULTIPLIER) active.push_back(static_cast<int>(j));
    out.active = Eigen::Map<VectorXi>(active.data(), static_cast<Index>(active.size()));
    const VectorXd slacks = soft.x.tail(m).cwiseMax(0.0);
    out.slack = slacks.sum();
    slack_squares = slacks.squaredNorm();
  }

  // The feet wrenches as external forces on their parent joints (StaticTorque.joint_forces).
  pinocchio::container::aligned_vector<pinocchio::Force> joint_forces(const VectorXd& wrenches) {
    pinocchio::container::aligned_vector<pinocchio::Force> fext(
        model_.njoints, pinocchio::Force::Zero());
    for (std::size_t k = 0; k < feet_.size(); ++k) {
      const pinocchio::Force wrench(wrenches.segment<3>(SPATIAL * k),
                                    wrenches.segment<3>(SPATIAL * k + 3));
      fext[foot_parent_[k]] += foot_in_joint_[k].act(wrench);
    }
    return fext;
  }

  // -- collisions (collisions.py) ----------------------------------------------------------

  Vector3d geometry_center(Index g) const {
    const SE3& placement = geom_data_.oMg[g];
    if (centred_) return placement.translation();
    return placement.act(Vector3d(geom_centers_.row(g).transpose()));
  }

  bool answered(int pair, double distance) const {
    return std::isfinite(distance) && distance >= deepest_(pair);
  }

  // The bounding-sphere piece of a pair in the world (collisions._sphere_pieces).
  void sphere_piece(int pair, Vector3d& a, Vector3d& b, Vector3d& normal, double& gap) const {
    const int ga = first_[pair], gb = second_[pair];
    const Vector3d ca = geometry_center(ga), cb = geometry_center(gb);
    const Vector3d d = cb - ca;
    const double length = d.norm();
    const Vector3d down(0.0, 0.0, -1.0);
    normal = length > 0.0 ? Vector3d(d / std::max(length, 1e-300)) : down;
    if (ground_[pair]) normal = down;
    a = ca + geom_radii_(ga) * normal;
    b = cb - geom_radii_(gb) * normal;
    if (ground_[pair]) b = Vector3d(a.x(), a.y(), 0.0);
    gap = ground_[pair] ? a.z() : length - geom_radii_(ga) - geom_radii_(gb);
  }

  // The pairs whose bounding spheres are within reach (collisions.Collisions.candidates).
  std::vector<int> candidates(double reach) const {
    std::vector<int> out;
    for (Index k = 0; k < static_cast<Index>(first_.size()); ++k) {
      const Vector3d gap = geometry_center(first_[k]) - geometry_center(second_[k]);
      const double clearance = ground_[k] ? gap.z() - pair_radii_(k) : gap.norm() - pair_radii_(k);
      if (clearance < reach) out.push_back(static_cast<int>(k));
    }
    return out;
  }

  // How far any point of geometry g can have moved since it was at ``then``: its frame's
  // translation plus its rotation's chord 2 sin(θ/2) times the geometry's reach from its
  // frame origin (metres).
  double displacement(Index g, const SE3& then) const {
    const SE3& now = geom_data_.oMg[g];
    const double cosine = std::clamp(
        0.5 * ((then.rotation().transpose() * now.rotation()).trace() - 1.0), -1.0, 1.0);
    return (now.translation() - then.translation()).norm() +
           std::sqrt(2.0 - 2.0 * cosine) * geom_reach_(g);
  }

  // Whether a pair is surely still beyond ``reach``: its distance at its last query minus
  // how far its two geometries moved since (a lower bound of the distance now) is beyond it,
  // so the query would not make it a near pair. Exact culling: the near pairs and their
  // distances are those of querying every candidate.
  bool still_far(int pair, double reach) const {
    const double last = queried_distance_[static_cast<std::size_t>(pair)];
    if (!std::isfinite(last)) return false;
    return last - displacement(first_[pair], queried_first_[static_cast<std::size_t>(pair)]) -
               displacement(second_[pair], queried_second_[static_cast<std::size_t>(pair)]) >=
           reach + CULLING_SLACK;
  }

  double distance(int pair) {
    const double d = pinocchio::computeDistance(geom_model_, geom_data_, pair).min_distance;
    if (answered(pair, d)) return d;
    Vector3d a, b, n;
    double gap;
    sphere_piece(pair, a, b, n, gap);
    return gap;
  }

  // The witness piece of a pair whose distance was just queried (collisions.witnesses).
  void witness(int pair, Pieces& out, Index row) const {
    const coal::DistanceResult& result = geom_data_.distanceResults[pair];
    Vector3d a = result.nearest_points[0], b = result.nearest_points[1], n = result.normal;
    if (!answered(pair, result.min_distance) || !a.allFinite() || !b.allFinite() ||
        !n.allFinite()) {
      double gap;
      sphere_piece(pair, a, b, n, gap);
    }
    const SE3& pa = geom_data_.oMg[first_[pair]];
    const SE3& pb = geom_data_.oMg[second_[pair]];
    out.pairs(row) = pair;
    out.slots(row) = 0;
    out.points_a.row(row) = (pa.rotation().transpose() * (a - pa.translation())).transpose();
    out.points_b.row(row) = (pb.rotation().transpose() * (b - pb.translation())).transpose();
    out.normals_a.row(row) = (pa.rotation().transpose() * n).transpose();
  }

  // Each piece's row margin − φ and its gradient (collisions.Collisions.rows), with data_ at q.
  void piece_rows(const Pieces& pieces, VectorXd& values, MatrixXd& jacobian) {
    Scope scope(timers_, ROWS);
    const Index n = pieces.size();
    values.resize(n);
    jacobian.resize(n, model_.nv);
    for (Index i = 0; i < n; ++i) {
      const int pair = pieces.pairs(i);
      const SE3& pa = geom_data_.oMg[first_[pair]];
      const SE3& pb = geom_data_.oMg[second_[pair]];
      const Vector3d a = pa.rotation() * pieces.points_a.row(i).transpose() + pa.translation();
      const Vector3d b = pb.rotation() * pieces.points_b.row(i).transpose() + pb.translation();
      const Vector3d normal = pa.rotation() * pieces.normals_a.row(i).transpose();
      values(i) = margin_ - normal.dot(b - a);
      const Eigen::RowVectorXd linear = normal.transpose() * data_.J.topRows<3>();
      const Vector3d ang_a = a.cross(normal) - normal.cross(b - a);
      const Vector3d ang_b = b.cross(normal);
      const Eigen::RowVectorXd row_a =
          (linear + ang_a.transpose() * data_.J.bottomRows<3>()).cwiseProduct(
              support_masks_.row(joint_a_[pair]));
      const Eigen::RowVectorXd row_b =
          (linear + ang_b.transpose() * data_.J.bottomRows<3>()).cwiseProduct(
              support_masks_.row(joint_b_[pair]));
      jacobian.row(i) = row_a - row_b;
    }
  }

  // The probed pieces of the pairs within the probe band (collisions.Collisions.probe).
  Pieces probe(const VectorXi& pairs, const VectorXd& distances, const Pieces& witnesses) {
    Scope scope(timers_, PROBES);
    std::vector<int> found_pair, found_slot;
    std::vector<Vector3d> found_a, found_b, found_n;
    for (Index i = 0; i < pairs.size(); ++i) {
      if (!(distances(i) < margin_ + probe_band_)) continue;
      const int k = pairs(i);
      const SE3 first = geom_data_.oMg[first_[k]];
      const SE3 second = geom_data_.oMg[second_[k]];
      const Vector3d b_world = second.act(Vector3d(witnesses.points_b.row(i).transpose()));
      const Vector3d normal = first.rotation() * witnesses.normals_a.row(i).transpose();
      const Matrix3d frame = tangent_frame(normal);
      std::vector<std::pair<Vector3d, Vector3d>> known{
          {witnesses.points_a.row(i).transpose(), witnesses.points_b.row(i).transpose()}};
      for (std::size_t slot = 0; slot < tilts_.size(); ++slot) {
        const Matrix3d rotation = frame * tilts_[slot] * frame.transpose();
        const SE3 tilted(rotation * second.rotation(),
                         rotation * (second.translation() - b_world) + b_world);
        geom_data_.oMg[second_[k]] = tilted;
        const coal::DistanceResult& result =
            pinocchio::computeDistance(geom_model_, geom_data_, k);
        if (!answered(k, result.min_distance)) continue;
        const Vector3d point_a = first.actInv(Vector3d(result.nearest_points[0]));
        const Vector3d point_b = tilted.actInv(Vector3d(result.nearest_points[1]));
        bool seen = false;
        for (const auto& ab : known)
          seen = seen || ((point_a - ab.first).cwiseAbs().maxCoeff() < SAME_POINT_M &&
                          (point_b - ab.second).cwiseAbs().maxCoeff() < SAME_POINT_M);
        if (seen) continue;
        known.emplace_back(point_a, point_b);
        found_pair.push_back(k);
        found_slot.push_back(static_cast<int>(slot) + 1);
        found_a.push_back(point_a);
        found_b.push_back(point_b);
        found_n.push_back(first.rotation().transpose() * Vector3d(result.normal));
      }
      geom_data_.oMg[second_[k]] = second;
    }
    Pieces out;
    out.resize(static_cast<Index>(found_pair.size()));
    for (std::size_t j = 0; j < found_pair.size(); ++j) {
      out.pairs(j) = found_pair[j];
      out.slots(j) = found_slot[j];
      out.points_a.row(j) = found_a[j].transpose();
      out.points_b.row(j) = found_b[j].transpose();
      out.normals_a.row(j) = found_n[j].transpose();
    }
    return out;
  }

  static Matrix3d tangent_frame(const Vector3d& normal) {
    Vector3d t1 = std::abs(normal.x()) < 0.9 ? Vector3d(0.0, normal.z(), -normal.y())
                                             : Vector3d(-normal.z(), 0.0, normal.x());
    t1 /= std::sqrt(t1.dot(t1));
    const Vector3d t2(normal.y() * t1.z() - normal.z() * t1.y(),
                      normal.z() * t1.x() - normal.x() * t1.z(),
                      normal.x() * t1.y() - normal.y() * t1.x());
    Matrix3d frame;
    frame << t1, t2, normal;
    return frame;
  }

  // -- feet (feet.py) ----------------------------------------------------------------------

  VectorXd feet_values(const Data& data) const {
    VectorXd out(SPATIAL * feet_.size());
    for (std::size_t k = 0; k < feet_.size(); ++k)
      out.segment<6>(SPATIAL * k) = pinocchio::log6(targets_[k].actInv(data.oMf[feet_[k]])).toVector();
    return out;
  }

  MatrixXd feet_jacobian(Data& data, const MatrixXd* local = nullptr) {
    MatrixXd out(SPATIAL * feet_.size(), model_.nv);
    for (std::size_t k = 0; k < feet_.size(); ++k) {
      pinocchio::Data::Matrix6x J = pinocchio::Data::Matrix6x::Zero(6, model_.nv);
      if (local)
        J = local->middleRows(SPATIAL * k, SPATIAL);
      else
        pinocchio::getFrameJacobian(model_, data, feet_[k], pinocchio::LOCAL, J);
      pinocchio::Data::Matrix6 Jlog;
      pinocchio::Jlog6(targets_[k].actInv(data.oMf[feet_[k]]), Jlog);
      out.middleRows(SPATIAL * k, SPATIAL) = Jlog * J;
    }
    return out;
  }

  // h(q) from the forward kinematics of the feet only (FeetProjection._feet_error).
  VectorXd feet_error(const VectorXd& q) {
    invalidate();  // the projection's kinematics replace the last point's in data_
    pinocchio::forwardKinematics(model_, data_, q);
    VectorXd out(SPATIAL * feet_.size());
    for (std::size_t k = 0; k < feet_.size(); ++k) {
      const SE3& placement = pinocchio::updateFramePlacement(model_, data_, feet_[k]);
      out.segment<6>(SPATIAL * k) = pinocchio::log6(targets_[k].actInv(placement)).toVector();
    }
    return out;
  }

  // x ⊕ dx, joints clipped to their bounds (PostureProblem.integrate).
  VectorXd integrate(const VectorXd& q, const VectorXd& dq) const {
    VectorXd out = pinocchio::integrate(model_, q, dq);
    const Index nj = lower_.size();
    out.tail(nj) = out.tail(nj).cwiseMax(lower_).cwiseMin(upper_);
    return out;
  }

  // The map h ↦ −Jᵀ(JJᵀ + δI)⁻¹h with joints at a bound held (FeetProjection._feet_step).
  struct FeetStep {
    const PostureKernel* kernel;
    MatrixXd jacobian;
    double damping;
    std::vector<bool> at_lower, at_upper;
    std::map<std::vector<bool>, std::pair<bool, MatrixXd>>* inverses;
    std::map<std::vector<bool>, std::pair<bool, MatrixXd>> own;

    const std::pair<bool, MatrixXd>& inverse(const std::vector<bool>& free) {
      auto& known = inverses ? *inverses : own;
      auto found = known.find(free);
      if (found != known.end()) return found->second;
      Index count = 0;
      for (bool f : free) count += f;
      MatrixXd rows(jacobian.rows(), count);
      for (Index j = 0, c = 0; j < static_cast<Index>(free.size()); ++j)
        if (free[j]) rows.col(c++) = jacobian.col(j);
      MatrixXd gram = rows * rows.transpose();
      gram.diagonal().array() += damping;
      // As numpy.linalg.inv: only an exactly singular matrix fails (non-finite entries).
      std::pair<bool, MatrixXd> entry{false, rows.transpose() * gram.partialPivLu().inverse()};
      entry.first = entry.second.allFinite();
      return known.emplace(free, entry).first->second;
    }

    bool valid() { return inverse(std::vector<bool>(jacobian.cols(), true)).first; }

    VectorXd operator()(const VectorXd& error) {
      const Index nv = jacobian.cols();
      const VectorXd move = -inverse(std::vector<bool>(nv, true)).second * error;
      std::vector<bool> free(nv, true);
      bool pushed = false;
      for (Index j = 0; j < nv; ++j) {
        if ((at_lower[j] && move(j) < 0.0) || (at_upper[j] && move(j) > 0.0)) {
          free[j] = false;
          pushed = true;
        }
      }
      if (!pushed) return move;
      VectorXd held = VectorXd::Zero(nv);
      const auto& reduced = inverse(free);
      if (reduced.first) {
        const VectorXd part = -reduced.second * error;
        for (Index j = 0, c = 0; j < nv; ++j)
          if (free[j]) held(j) = part(c++);
      }
      return held;
    }
  };

  FeetStep feet_step(const MatrixXd& jacobian, const VectorXd& q, double damping,
                     std::map<std::vector<bool>, std::pair<bool, MatrixXd>>* inverses) const {
    FeetStep step{this, jacobian, damping, {}, {}, inverses, {}};
    const Index nv = model_.nv, nq_base = model_.nq - lower_.size();
    step.at_lower.assign(nv, false);
    step.at_upper.assign(nv, false);
    for (Index j = 0; j < lower_.size(); ++j) {
      step.at_lower[BASE_NV + j] = q(nq_base + j) <= lower_(j);
      step.at_upper[BASE_NV + j] = q(nq_base + j) >= upper_(j);
    }
    return step;
  }

  // max |v_i|, NaN when any entry is not finite (as numpy's max; Eigen's may skip NaN).
  static double largest(const VectorXd& v) {
    return v.allFinite() ? v.cwiseAbs().maxCoeff() : std::numeric_limits<double>::quiet_NaN();
  }

  // x moved onto both feet's targets, or None (FeetProjection.project).
  bp::object project(const VectorXd& x, const bp::object& near) {
    MatrixXd jacobian;
    if (!near.is_none()) jacobian = bp::extract<MatrixXd>(near);
    VectorXd moved;
    return project_point(x, near.is_none() ? nullptr : &jacobian, moved) ? bp::object(moved)
                                                                          : bp::object();
  }

  // x moved onto the feet's targets into ``out`` (false: they cannot be reached), with the
  // chord method on ``near`` (a nearby point's J_h) first when given.
  bool project_point(const VectorXd& x, const MatrixXd* near, VectorXd& out) {
    Scope scope(timers_, PROJECTION);
    VectorXd q = x;
    VectorXd error = feet_error(q);
    double worst = largest(error);
    if (near && std::isfinite(worst)) {
      const MatrixXd& jacobian = *near;
      if (!(chord_jacobian_.rows() == jacobian.rows() && chord_jacobian_.cols() == jacobian.cols() &&
            chord_jacobian_ == jacobian)) {
        chord_jacobian_ = jacobian;
        chord_inverses_.clear();
      }
      FeetStep chord = feet_step(chord_jacobian_, q, 0.0, &chord_inverses_);
      const bool usable = chord.valid();
      for (int it = 0; it < PROJECTION_ITERATIONS; ++it) {
        if (worst <= PROJECTION_TOLERANCE || !usable) break;
        const VectorXd moved = integrate(q, chord(error));
        const VectorXd moved_error = feet_error(moved);
        const double moved_worst = largest(moved_error);
        if (!(moved_worst <= 0.5 * worst)) break;
        q = moved;
        error = moved_error;
        worst = moved_worst;
      }
    }
    double damping = 1e-9;
    for (int it = 0; it < PROJECTION_ITERATIONS; ++it) {
      if (!std::isfinite(worst)) return false;
      if (worst <= PROJECTION_TOLERANCE) {
        out = q;
        return true;
      }
      pinocchio::computeJointJacobians(model_, data_, q);
      pinocchio::updateFramePlacements(model_, data_);
      const MatrixXd jacobian = feet_jacobian(data_);
      bool accepted = false;
      while (damping < 1e3) {
        FeetStep step = feet_step(jacobian, q, damping, nullptr);
        if (!step.valid()) return false;
        VectorXd move = step(error);
        const double longest = largest(move);
        if (longest > PROJECTION_STEP) move *= PROJECTION_STEP / longest;
        const VectorXd moved = integrate(q, move);
        const VectorXd moved_error = feet_error(moved);
        const double moved_worst = largest(moved_error);
        if (moved_worst < worst) {
          q = moved;
          error = moved_error;
          worst = moved_worst;
          damping = std::max(1e-9, 0.1 * damping);
          accepted = true;
          break;
        }
        damping *= 10.0;
      }
      if (!accepted) return false;
    }
    if (worst > PROJECTION_TOLERANCE) return false;
    out = q;
    return true;
  }

  // -- the problem's protocol ----------------------------------------------------------------

  // Values at q (PostureProblem.evaluate).
  PointValues evaluate_point(const VectorXd& q) {
    PointValues out;
    out.x = q;
    if (!q.allFinite()) {
      // NaN values of the usual shapes and no pair near (what the reference computes there),
      // without handing NaN to the collision queries.
      const double nan = std::numeric_limits<double>::quiet_NaN();
      const Index n_wrench = mode_ == GRAVITY ? 0 : SPATIAL * static_cast<Index>(feet_.size());
      out.cost = nan;
      out.eq = VectorXd::Constant(SPATIAL * static_cast<Index>(feet_.size()), nan);
      out.groups = VectorXd::Constant(com_offsets_.size(), nan);
      out.torque.torques = VectorXd::Constant(nominal_joints_.size(), nan);
      out.torque.wrenches = VectorXd::Constant(n_wrench, nan);
      out.torque.nu = VectorXd::Constant(mode_ == GRAVITY ? 0 : BASE_NV, nan);
      out.torque.active.resize(0);
      out.torque.slack = out.torque.value = nan;
      out.pairs.resize(0);
      out.distances.resize(0);
      out.witnesses.resize(0);
      return out;
    }
    kinematics(q);
    const MatrixXd jc = foot_jacobians();
    out.torque = torque_state(q, jc);
    const VectorXd deviation = q.tail(nominal_joints_.size()) - nominal_joints_;
    const double closeness = nominal_weight_ * deviation.squaredNorm();
    const double reach = margin_ + activation_distance_;
    std::vector<int> near;
    std::vector<double> near_distances;
    {
      Scope scope(timers_, DISTANCES);
      for (int k : candidates(reach)) {
        if (still_far(k, reach)) continue;
        const double d = distance(k);
        queried_distance_[static_cast<std::size_t>(k)] = d;
        queried_first_[static_cast<std::size_t>(k)] = geom_data_.oMg[first_[k]];
        queried_second_[static_cast<std::size_t>(k)] = geom_data_.oMg[second_[k]];
        if (d < reach) {
          near.push_back(k);
          near_distances.push_back(d);
        }
      }
      const Index n_near = static_cast<Index>(near.size());
      out.witnesses.resize(n_near);
      out.pairs.resize(n_near);
      out.distances.resize(n_near);
      for (Index i = 0; i < n_near; ++i) {
        out.pairs(i) = near[i];
        out.distances(i) = near_distances[i];
        witness(near[i], out.witnesses, i);
      }
    }
    const Index n_near = out.pairs.size();
    const Index n_com = com_offsets_.size();
    out.groups.resize(n_com + n_near);
    out.groups.head(n_com) = com_values();
    out.groups.tail(n_near) = (margin_ - out.distances.array()).matrix();
    out.cost = (out.torque.value + closeness) / cost_scale_;
    out.eq = feet_values(data_);
    return out;
  }

  VectorXd com_values() const {
    return com_normals_ * com_.head<2>() - (com_offsets_.array() - com_margin_).matrix();
  }

  // (cost, eq, group_values, pairs, distances, torques, wrenches, nu, active, slack,
  // torque_value, witness pieces (pairs, points_a, points_b, normals_a)).
  static bp::tuple values_tuple(const PointValues& v) {
    const Pieces& w = v.witnesses;
    return bp::make_tuple(v.cost, v.eq, v.groups, v.pairs, v.distances, v.torque.torques,
                          v.torque.wrenches, v.torque.nu, v.torque.active, v.torque.slack,
                          v.torque.value,
                          bp::make_tuple(w.pairs, w.points_a, w.points_b, w.normals_a));
  }

  bp::tuple evaluate(const VectorXd& q) { return values_tuple(evaluate_point(q)); }

  // The torque cost's gradient (and Gauss–Newton residual Jacobian R) at q with the state's
  // wrenches held (StaticTorque.linearize).
  void torque_derivatives(const VectorXd& q, const MatrixXd& jc, const VectorXd& torques,
                          const VectorXd& wrenches, const VectorXd& nu, const VectorXi& active,
                          bool curvature, VectorXd& gradient, MatrixXd& residual) {
    Scope scope(timers_, TORQUE_DERIVATIVES);
    const Index nv = model_.nv;
    if (mode_ == GRAVITY) {
      MatrixXd dg = MatrixXd::Zero(nv, nv);
      pinocchio::computeGeneralizedGravityDerivatives(model_, data_, q, dg);
      const MatrixXd tau_jac = dg.bottomRows(nv - BASE_NV);
      gradient = 2.0 * tau_jac.transpose() * torques;
      residual = curvature ? tau_jac : MatrixXd(0, nv);
      return;
    }
    MatrixXd dr = MatrixXd::Zero(nv, nv);
    pinocchio::computeStaticTorqueDerivatives(model_, data_, q, joint_forces(wrenches), dr);
    VectorXd weights(nv);
    weights << nu, 2.0 * torques;
    gradient = dr.transpose() * weights;
    if (!curvature) {
      residual.resize(0, nv);
      return;
    }
    // R = ∂τ/∂q − J_aᵀ M with δλ = M dq (StaticTorque._reduced_residual).
    const MatrixXd jb = jc.leftCols(BASE_NV);
    const MatrixXd ja = jc.rightCols(nv - BASE_NV);
    const Index n = ja.rows(), m = active.size();
    MatrixXd held(m, contact_rows_.cols());
    for (Index i = 0; i < m; ++i) held.row(i) = contact_rows_.row(active(i));
    MatrixXd kkt = MatrixXd::Zero(n + BASE_NV + m, n + BASE_NV + m);
    kkt.topLeftCorner(n, n) = 2.0 * ja * ja.transpose();
    kkt.block(0, n, n, BASE_NV) = -jb;
    kkt.block(0, n + BASE_NV, n, m) = held.transpose();
    kkt.block(n, 0, BASE_NV, n) = jb.transpose();
    kkt.block(n + BASE_NV, 0, m, n) = held;
    const MatrixXd tau_jac = dr.bottomRows(nv - BASE_NV);
    MatrixXd rhs = MatrixXd::Zero(n + BASE_NV + m, nv);
    rhs.topRows(n) = 2.0 * ja * tau_jac;
    rhs.middleRows(n, BASE_NV) = dr.topRows(BASE_NV);
    Eigen::PartialPivLU<MatrixXd> lu(kkt);
    MatrixXd response = lu.solve(rhs);
    if (!response.allFinite() || std::abs(lu.determinant()) == 0.0)
      response = kkt.completeOrthogonalDecomposition().solve(rhs);
    residual = tau_jac - ja.transpose() * response.topRows(n);
  }

  // Derivatives at q (PostureProblem.linearize) for the given torque state and pieces, the
  // cost's in scaled units (NaN everywhere at a non-finite q).
  Derivatives derivatives(const VectorXd& q, const TorqueState& torque, const Pieces& pieces,
                          bool curvature) {
    Derivatives out;
    const Index nv = model_.nv;
    if (!q.allFinite()) {
      const double nan = std::numeric_limits<double>::quiet_NaN();
      const Index n_feet = SPATIAL * static_cast<Index>(feet_.size());
      const Index n_com = com_offsets_.size(), n_pieces = pieces.size();
      out.gradient = VectorXd::Constant(nv, nan);
      if (curvature) out.model = MatrixXd::Constant(nv, nv, nan);
      out.eq_jacobian = MatrixXd::Constant(n_feet, nv, nan);
      out.com_values = VectorXd::Constant(n_com, nan);
      out.com_jacobian = MatrixXd::Constant(n_com, nv, nan);
      out.piece_values = VectorXd::Constant(n_pieces, nan);
      out.piece_jacobian = MatrixXd::Constant(n_pieces, nv, nan);
      return out;
    }
    if (!(queried_.size() == q.size() && queried_ == q)) kinematics(q);
    const MatrixXd jc = foot_jacobians();
    MatrixXd residual;
    torque_derivatives(q, jc, torque.torques, torque.wrenches, torque.nu, torque.active,
                       curvature, out.gradient, residual);
    const Index nj = nominal_joints_.size();
    out.gradient.tail(nj) += 2.0 * nominal_weight_ * (q.tail(nj) - nominal_joints_);
    out.gradient /= cost_scale_;
    if (curvature) {
      MatrixXd gauss_newton = 2.0 * residual.transpose() * residual;
      if (nominal_weight_ > 0.0)
        gauss_newton.bottomRightCorner(nj, nj).diagonal().array() += 2.0 * nominal_weight_;
      out.model = gauss_newton / cost_scale_;
    }
    {
      Scope scope(timers_, FEET_COM);
      out.eq_jacobian = feet_jacobian(data_, &jc);
      out.com_values = com_values();
      out.com_jacobian = com_normals_ * com_jacobian_.topRows<2>();
    }
    piece_rows(pieces, out.piece_values, out.piece_jacobian);
    return out;
  }

  // (gradient, curvature or None, eq_jacobian, com_values, com_jacobian, piece_values,
  // piece_jacobian).
  bp::tuple linearize(const VectorXd& q, const VectorXd& torques, const VectorXd& wrenches,
                      const VectorXd& nu, const VectorXi& active, const VectorXi& piece_pairs,
                      const MatrixXd& points_a, const MatrixXd& points_b,
                      const MatrixXd& normals_a, bool curvature) {
    TorqueState torque;
    torque.torques = torques;
    torque.wrenches = wrenches;
    torque.nu = nu;
    torque.active = active;
    const Derivatives d =
        derivatives(q, torque, pieces_of(piece_pairs, points_a, points_b, normals_a), curvature);
    bp::object model;
    if (curvature) model = bp::object(d.model);
    return bp::make_tuple(d.gradient, model, d.eq_jacobian, d.com_values, d.com_jacobian,
                          d.piece_values, d.piece_jacobian);
  }

  // ±∇f + J_hᵀν + J_COMᵀμ_COM + J_piecesᵀμ_pieces at each row of ``points`` with the given
  // pieces and multipliers (PostureProblem.lagrangian_gradient, one point per row): the
  // certificate's difference Hessian in one call. Each point needs its kinematics, torque state
  // and derivatives, not its distances (the pieces are fixed); a non-finite point gives NaN.
  MatrixXd lagrangian_gradients(const MatrixXd& points, double sign,
                                const VectorXd& eq_multipliers,
                                const VectorXd& row_multipliers, const VectorXi& piece_pairs,
                                const MatrixXd& points_a, const MatrixXd& points_b,
                                const MatrixXd& normals_a) {
    const Pieces pieces = pieces_of(piece_pairs, points_a, points_b, normals_a);
    const Index n_com = com_offsets_.size(), n_pieces = pieces.size();
    if (points.cols() != model_.nq || eq_multipliers.size() != SPATIAL * Index(feet_.size()) ||
        row_multipliers.size() != n_com + n_pieces)
      throw std::invalid_argument("lagrangian_gradients: points must have nq columns, one "
                                  "multiplier per foot row and per COM and piece row");
    MatrixXd out(points.rows(), model_.nv);
    for (Index r = 0; r < points.rows(); ++r) {
      const VectorXd q = points.row(r).transpose();
      if (!q.allFinite()) {
        out.row(r).setConstant(std::numeric_limits<double>::quiet_NaN());
        continue;
      }
      kinematics(q);
      const TorqueState torque = torque_state(q, foot_jacobians());
      const Derivatives d = derivatives(q, torque, pieces, false);
      out.row(r) = (sign * d.gradient + d.eq_jacobian.transpose() * eq_multipliers +
                    d.com_jacobian.transpose() * row_multipliers.head(n_com) +
                    d.piece_jacobian.transpose() * row_multipliers.tail(n_pieces))
                       .transpose();
    }
    return out;
  }

  static Pieces pieces_of(const VectorXi& pairs, const MatrixXd& points_a,
                          const MatrixXd& points_b, const MatrixXd& normals_a,
                          const VectorXi* slots = nullptr) {
    Pieces pieces;
    pieces.pairs = pairs;
    pieces.slots = slots ? *slots : VectorXi(VectorXi::Zero(pairs.size()));
    pieces.points_a = points_a;
    pieces.points_b = points_b;
    pieces.normals_a = normals_a;
    return pieces;
  }

  // Rows of pieces at q (Collisions.rows): (values, jacobian).
  bp::tuple rows(const VectorXd& q, const VectorXi& piece_pairs, const MatrixXd& points_a,
                 const MatrixXd& points_b, const MatrixXd& normals_a) {
    if (!(queried_.size() == q.size() && queried_ == q)) kinematics(q);
    const Pieces pieces = pieces_of(piece_pairs, points_a, points_b, normals_a);
    VectorXd values;
    MatrixXd jacobian;
    piece_rows(pieces, values, jacobian);
    return bp::make_tuple(values, jacobian);
  }

  // The probed pieces at q for the pairs (with their distances and witness pieces).
  bp::tuple probe_pieces(const VectorXd& q, const VectorXi& pairs, const VectorXd& distances,
                         const MatrixXd& points_a, const MatrixXd& points_b,
                         const MatrixXd& normals_a) {
    if (!(queried_.size() == q.size() && queried_ == q)) kinematics(q);
    const Pieces found = probe(pairs, distances, pieces_of(pairs, points_a, points_b, normals_a));
    return bp::make_tuple(found.pairs, found.slots, found.points_a, found.points_b,
                          found.normals_a);
  }

  // Distances of exactly these pairs at q (Collisions.evaluate_pairs).
  VectorXd pair_distances(const VectorXd& q, const VectorXi& pairs) {
    if (!(queried_.size() == q.size() && queried_ == q)) kinematics(q);
    VectorXd out(pairs.size());
    for (Index i = 0; i < pairs.size(); ++i) out(i) = distance(pairs(i));
    return out;
  }

  VectorXd integrate_py(const VectorXd& q, const VectorXd& dq) const { return integrate(q, dq); }

  // -- the SQP's loop (sqp.hpp) ------------------------------------------------------------

  using Values = PointValues;
  using PiecesType = Pieces;
  static constexpr long SLOTS_PER_PAIR = 8;  // collisions.SLOTS_PER_PAIR: row key = 8 pair + slot

  // The timer of the loop's QPs (sqp.hpp), running until destroyed.
  Scope qp_timer() { return Scope(timers_, SQP_QP); }

  static Pieces concatenate(const Pieces& a, const Pieces& b) {
    Pieces out;
    out.resize(a.size() + b.size());
    out.pairs << a.pairs, b.pairs;
    out.slots << a.slots, b.slots;
    out.points_a << a.points_a, b.points_a;
    out.points_b << a.points_b, b.points_b;
    out.normals_a << a.normals_a, b.normals_a;
    return out;
  }

  // The groups' keys at a point: the COM edges (−1, −2, …), then the near pairs.
  std::vector<long> group_keys(const PointValues& v) const {
    std::vector<long> keys;
    for (Index i = 0; i < com_offsets_.size(); ++i) keys.push_back(-1 - i);
    for (Index i = 0; i < v.pairs.size(); ++i) keys.push_back(v.pairs(i));
    return keys;
  }

  // Joint bounds as bounds on dx; the base is free (PostureProblem.step_bounds).
  void step_bounds(const VectorXd& x, VectorXd& lower, VectorXd& upper) const {
    const Index nj = lower_.size();
    lower = VectorXd::Constant(model_.nv, -std::numeric_limits<double>::infinity());
    upper = VectorXd::Constant(model_.nv, std::numeric_limits<double>::infinity());
    lower.tail(nj) = lower_ - x.tail(nj);
    upper.tail(nj) = upper_ - x.tail(nj);
  }

  VectorXd difference(const VectorXd& q0, const VectorXd& q1) const {
    return pinocchio::difference(model_, q0, q1);
  }

  // One local solve (sqp.SqpSolver.solve) from x0 with the settings ``options`` (SqpSettings'
  // fields and the problem's gradient_scale), cut after ``seconds`` or when ``should_stop()``
  // (None: never) is true; ``hessian`` (None: the initial one) warm-starts BFGS. Returns
  // (status, iterations, evaluations, kkt, refined, enrichments, penalty, box, bfgs, the
  // values at the last point (as evaluate's) and its x, its pieces (pairs, slots, points_a,
  // points_b, normals_a)). ``relax`` (None: hand the iteration back) solves a QP, elastic
  // when inconsistent: relax(P, c, A_eq, b_eq, A_in, b_in, lower, upper, penalty) returns the
  // step's (x, eq, ineq, bound multipliers, elastic) or None. ``resume`` (None: a new solve from x0)
  // goes on from the reference's iterate x0: (penalty, box, refined, evaluations, iterations).
  // Runs without the GIL (taken again to ask should_stop and relax).
  bp::tuple sqp(const VectorXd& x0, double sign, const bp::dict& options, double seconds,
                const bp::object& should_stop, const bp::object& hessian,
                const bp::object& relax, const bp::object& resume) {
    SqpOptions o;
    auto number = [&](const char* key, double& field) {
      if (options.has_key(key)) field = bp::extract<double>(options[key]);
    };
    auto integer = [&](const char* key, int& field) {
      if (options.has_key(key)) field = bp::extract<int>(options[key]);
    };
    integer("max_iterations", o.max_iterations);
    integer("max_backtracks", o.max_backtracks);
    integer("max_enrichments", o.max_enrichments);
    number("kkt_tolerance", o.kkt_tolerance);
    number("eq_tolerance", o.eq_tolerance);
    number("ineq_tolerance", o.ineq_tolerance);
    number("max_step", o.max_step);
    number("min_step", o.min_step);
    number("box_growth", o.box_growth);
    number("box_full_fraction", o.box_full_fraction);
    number("initial_hessian", o.initial_hessian);
    number("max_curvature", o.max_curvature);
    number("armijo", o.armijo);
    number("backtrack", o.backtrack);
    number("initial_penalty", o.initial_penalty);
    number("max_penalty", o.max_penalty);
    number("penalty_margin", o.penalty_margin);
    number("penalty_memory", o.penalty_memory);
    number("infeasible_penalty_growth", o.infeasible_penalty_growth);
    number("penalty_descent", o.penalty_descent);
    number("elastic_penalty", o.elastic_penalty);
    number("elastic_penalty_factor", o.elastic_penalty_factor);
    number("elastic_penalty_cut", o.elastic_penalty_cut);
    number("elastic_regularization", o.elastic_regularization);
    number("gradient_scale", o.gradient_scale);
    if (options.has_key("compiled_elastic"))
      o.compiled_elastic = bp::extract<bool>(options["compiled_elastic"]);
    const std::string refine = bp::extract<std::string>(options["refine"]);
    o.refine = refine == "kink" ? RefineMode::KINK : refine == "adaptive" ? RefineMode::ADAPTIVE
               : refine == "always" ? RefineMode::ALWAYS : RefineMode::NEVER;
    const MatrixXd warm = hessian.is_none() ? MatrixXd() : MatrixXd(bp::extract<MatrixXd>(hessian));
    using Clock = std::chrono::steady_clock;
    const auto deadline = std::isfinite(seconds)
        ? Clock::now() + std::chrono::duration_cast<Clock::duration>(
              std::chrono::duration<double>(std::max(seconds, 0.0)))
        : Clock::time_point::max();
    bool raised = false;  // should_stop or relax raised: its Python error is set, rethrown below
    std::function<bool()> stop;
    if (!should_stop.is_none()) {
      stop = [&]() {
        const PyGILState_STATE gil = PyGILState_Ensure();
        bool answer = true;
        try {
          answer = bp::extract<bool>(should_stop());
        } catch (const bp::error_already_set&) {
          raised = true;
        }
        PyGILState_Release(gil);
        return answer;
      };
    }
    SqpLoop<PostureKernel>::Relaxation relaxation;
    if (!relax.is_none()) {
      relaxation = [&](const SqpQp& qp, double penalty) {
        SqpLoop<PostureKernel>::QpAnswer answer;
        BoundedQpResult& out = answer.solution;
        const PyGILState_STATE gil = PyGILState_Ensure();
        try {
          const bp::object step = relax(qp.P, qp.c, qp.A_eq, qp.b_eq, qp.A_in, qp.b_in,
                                        qp.lower, qp.upper, penalty);
          if (!step.is_none()) {
            out.x = bp::extract<VectorXd>(step[0]);
            out.eq_multipliers = bp::extract<VectorXd>(step[1]);
            out.ineq_multipliers = bp::extract<VectorXd>(step[2]);
            out.bound_multipliers = bp::extract<VectorXd>(step[3]);
            answer.relaxed = bp::extract<bool>(step[4]);
            out.solved = out.x.size() == qp.c.size() &&
                         out.eq_multipliers.size() == qp.b_eq.size() &&
                         out.ineq_multipliers.size() == qp.b_in.size() &&
                         out.bound_multipliers.size() == qp.c.size();
          }
        } catch (const bp::error_already_set&) {
          raised = true;
        }
        PyGILState_Release(gil);
        return answer;
      };
    }
    SqpLoop<PostureKernel> loop(*this, o, relaxation);
    std::optional<SqpResume> from;
    if (!resume.is_none()) {
      from = SqpResume();
      from->penalty = bp::extract<double>(resume[0]);
      from->box = bp::extract<double>(resume[1]);
      from->refined = bp::extract<bool>(resume[2]);
      from->evaluations = bp::extract<int>(resume[3]);
      from->iterations = bp::extract<int>(resume[4]);
    }
    SqpLoop<PostureKernel>::State state;
    auto problem_seconds = [&]() {
      double total = 0.0;
      for (Part part : PROBLEM_PARTS) total += timers_.seconds[part];
      return total;
    };
    const double problem_before = problem_seconds();
    {
      PyThreadState* released = PyEval_SaveThread();
      Scope scope(timers_, SQP_LOOP);
      try {
        state = loop.solve(x0, sign, deadline, stop, warm, from);
      } catch (...) {
        PyEval_RestoreThread(released);
        throw;
      }
      PyEval_RestoreThread(released);
    }
    timers_.seconds[SQP_PROBLEM] += problem_seconds() - problem_before;
    timers_.calls[SQP_PROBLEM] += 1;
    if (raised) bp::throw_error_already_set();
    const Pieces& p = state.lin.pieces;
    return bp::make_tuple(
        bp::make_tuple(status_name(state.status), state.iterations, state.evaluations, state.kkt,
                       state.refined, state.enrichments, state.penalty, state.box),
        state.bfgs, values_tuple(state.lin.ev), state.lin.ev.x,
        bp::make_tuple(p.pairs, p.slots, p.points_a, p.points_b, p.normals_a));
  }

  // {part: (seconds, calls)} since the last reset.
  bp::dict timings() const {
    bp::dict out;
    for (int k = 0; k < PART_COUNT; ++k)
      out[PART_NAMES[k]] = bp::make_tuple(timers_.seconds[k], timers_.calls[k]);
    return out;
  }

  void reset_timings() { timers_ = Timers(); }

 private:
  Model model_;
  GeometryModel geom_model_;
  // One Data for everything (a Data of a 34-DoF robot is about 2 MB): the torques and their
  // derivatives recompute the same placements and joint Jacobians of the same q, and the
  // projection, which moves q, invalidates the kinematics it overwrites.
  Data data_;
  GeometryData geom_data_;
  CostMode mode_ = CONTACT;
  MatrixXd contact_rows_;
  VectorXd contact_offsets_;
  double infeasibility_price_ = 1.0;
  std::vector<pinocchio::FrameIndex> feet_;
  std::vector<SE3> targets_;
  std::vector<pinocchio::JointIndex> foot_parent_;
  std::vector<SE3> foot_in_joint_;
  std::vector<int> first_, second_, joint_a_, joint_b_;
  std::vector<bool> ground_;
  VectorXd pair_radii_, deepest_;
  MatrixXd geom_centers_;
  VectorXd geom_radii_;
  VectorXd geom_reach_;  // per geometry: the farthest any of its points is from its frame, m
  // Per pair: its distance at its last query and where its two geometries were then.
  std::vector<double> queried_distance_;
  std::vector<SE3> queried_first_, queried_second_;
  bool centred_ = false;
  MatrixXd support_masks_;
  double margin_ = 0.0, activation_distance_ = 0.0, probe_band_ = 0.0;
  std::vector<Matrix3d> tilts_;
  MatrixXd com_normals_;
  VectorXd com_offsets_;
  double com_margin_ = 0.0;
  VectorXd nominal_joints_;
  double nominal_weight_ = 0.0, cost_scale_ = 1.0;
  VectorXd lower_, upper_;
  // Kinematics of the last q (data_, geom_data_): linearize reuses them at an evaluated point.
  VectorXd queried_;
  Vector3d com_;
  MatrixXd com_jacobian_;
  MatrixXd chord_jacobian_;
  std::map<std::vector<bool>, std::pair<bool, MatrixXd>> chord_inverses_;
  Timers timers_;
};

// The dual QP on its own, for the tests against DAQP: (solved, x, ν, μ, iterations).
bp::tuple dual_qp(const MatrixXd& H, const VectorXd& c, const MatrixXd& A_eq,
                  const VectorXd& b_eq, const MatrixXd& A_in, const VectorXd& b_in) {
  const DualQpResult r = solve_dual_qp(H, c, A_eq, b_eq, A_in, b_in);
  return bp::make_tuple(r.solved, r.x, r.eq_multipliers, r.ineq_multipliers, r.iterations);
}

// The SQP's QP (bounds as rows) on its own, for the tests against DAQP:
// (solved, x, ν, μ, w, iterations).
// ``rows``, ``at_upper``, ``at_lower``: a warm start (ActiveSet), lists of indices.
bp::tuple bounded_qp(const MatrixXd& H, const VectorXd& c, const MatrixXd& A_eq,
                     const VectorXd& b_eq, const MatrixXd& A_in, const VectorXd& b_in,
                     const VectorXd& lower, const VectorXd& upper, const bp::list& rows,
                     const bp::list& at_upper, const bp::list& at_lower) {
  auto indices = [](const bp::list& list) {
    std::vector<int> out;
    for (Index i = 0; i < bp::len(list); ++i) out.push_back(bp::extract<int>(list[i]));
    return out;
  };
  const ActiveSet start{indices(rows), indices(at_upper), indices(at_lower)};
  const BoundedQpResult r =
      solve_bounded_qp(H, c, A_eq, b_eq, A_in, b_in, lower, upper, start);
  return bp::make_tuple(r.solved, r.x, r.eq_multipliers, r.ineq_multipliers,
                        r.bound_multipliers, r.iterations);
}

}  // namespace mpm_native

BOOST_PYTHON_MODULE(_native) {
  using mpm_native::PostureKernel;
  eigenpy::enableEigenPy();
  eigenpy::enableEigenPySpecific<Eigen::VectorXi>();
  bp::class_<PostureKernel, boost::noncopyable>(
      "PostureKernel",
      "The posture problem's evaluation, linearization and feet projection in C++ "
      "(mpm_ros.core.native).",
      bp::init<const pinocchio::Model&, const pinocchio::GeometryModel&,
               const pinocchio::GeometryData&, const bp::dict&>())
      .def("evaluate", &PostureKernel::evaluate)
      .def("linearize", &PostureKernel::linearize)
      .def("rows", &PostureKernel::rows)
      .def("lagrangian_gradients", &PostureKernel::lagrangian_gradients)
      .def("probe", &PostureKernel::probe_pieces)
      .def("pair_distances", &PostureKernel::pair_distances)
      .def("project", &PostureKernel::project)
      .def("integrate", &PostureKernel::integrate_py)
      .def("sqp", &PostureKernel::sqp)
      .def("timings", &PostureKernel::timings)
      .def("reset_timings", &PostureKernel::reset_timings);
  bp::def("dual_qp", &mpm_native::dual_qp);
  bp::def("bounded_qp", &mpm_native::bounded_qp);
}
