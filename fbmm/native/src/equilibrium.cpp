#include "fbmm/equilibrium.hpp"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea.hpp>

namespace fbmm {
namespace {

// The passive elements' generalised force at rest (v = 0) at q, after the kinematics they read (placements, frames,
// joint Jacobians) are computed in data.
void rest_forces(const Model& model, Data& data, const std::vector<std::shared_ptr<ForceElement>>& elements,
                 const Vec& q, const Vec& zeros, Vec& tau) {
  pinocchio::forwardKinematics(model, data, Eigen::Ref<const Vec>(q), Eigen::Ref<const Vec>(zeros));
  pinocchio::updateFramePlacements(model, data);
  pinocchio::computeJointJacobians(model, data);
  const StepContext ctx{model, data, q, zeros, 0.0, 0.0};
  tau.setZero();
  for (const auto& el : elements) el->compute(ctx, tau);
}

struct Residual {
  const Model& model;
  Data& data;
  const std::vector<std::shared_ptr<ForceElement>>& elements;
  const Vec& q_ref;
  const std::vector<int>& flexible;
  const Vec3* ee_force;
  int ee_frame;
  Vec dv, q, zeros, tau;
  Jacobian jac;

  Residual(const Model& m, Data& d, const std::vector<std::shared_ptr<ForceElement>>& els, const Vec& qr,
           const std::vector<int>& flex, const Vec3* f, int ee)
      : model(m), data(d), elements(els), q_ref(qr), flexible(flex), ee_force(f), ee_frame(ee),
        dv(Vec::Zero(m.nv)), q(m.nq), zeros(Vec::Zero(m.nv)), tau(m.nv), jac(Jacobian::Zero(6, m.nv)) {}

  void configuration(const Vec& x) {
    dv.setZero();
    for (std::size_t i = 0; i < flexible.size(); ++i) dv[flexible[i]] = x[static_cast<Eigen::Index>(i)];
    pinocchio::integrate(model, q_ref, dv, q);
  }

  Vec operator()(const Vec& x) {
    configuration(x);
    const Eigen::Ref<const Vec> qr(q);
    const Vec g = pinocchio::computeGeneralizedGravity(model, data, qr);
    rest_forces(model, data, elements, q, zeros, tau);
    if (ee_force != nullptr) {
      jac.setZero();
      pinocchio::getFrameJacobian(model, data, static_cast<pinocchio::FrameIndex>(ee_frame),
                                  pinocchio::LOCAL_WORLD_ALIGNED, jac);
      tau += jac.topRows<3>().transpose() * (*ee_force);
    }
    Vec r(static_cast<Eigen::Index>(flexible.size()));
    for (std::size_t i = 0; i < flexible.size(); ++i) r[static_cast<Eigen::Index>(i)] = g[flexible[i]] - tau[flexible[i]];
    return r;
  }
};

Mat central_jacobian(Residual& residual, const Vec& x) {
  const auto n = x.size();
  Mat jac(n, n);
  for (Eigen::Index j = 0; j < n; ++j) {
    const double h = 1e-7 * std::max(1.0, std::abs(x[j]));
    Vec xp = x, xm = x;
    xp[j] += h;
    xm[j] -= h;
    jac.col(j) = (residual(xp) - residual(xm)) / (2.0 * h);
  }
  return jac;
}

// Newton's method from x, to the root's rounding, starting from the Jacobian in jac when it has the right size
// (a chord with Broyden's updates while each step at least halves the residual, a fresh central-difference
// Jacobian where one does not). Leaves the root in x and the last Jacobian in jac; false if it did not converge.
bool newton(Residual& residual, Vec& x, Mat& jac) {
  const auto n = x.size();
  Vec r = residual(x);
  bool fresh = false;  // jac was computed at this x
  if (jac.rows() != n || jac.cols() != n || !jac.allFinite()) {
    jac = central_jacobian(residual, x);
    fresh = true;
  }
  Eigen::PartialPivLU<Mat> lu(jac);
  double r_max = r.cwiseAbs().maxCoeff();
  for (int it = 0; it < 60; ++it) {
    const Vec dx = lu.solve(-r);
    const bool finite = dx.allFinite();
    const bool tiny = finite && dx.cwiseAbs().maxCoeff() <= 1e-14 * (1.0 + x.cwiseAbs().maxCoeff());
    Vec x_new = x + dx;
    Vec r_new = finite ? residual(x_new) : Vec();
    const double r_new_max = finite ? r_new.cwiseAbs().maxCoeff() : std::numeric_limits<double>::infinity();
    if (!fresh && !tiny && !(r_new_max <= 0.5 * r_max)) {  // a Jacobian from elsewhere that does not serve
      jac = central_jacobian(residual, x);
      lu.compute(jac);
      fresh = true;
      continue;
    }
    if (!finite) break;
    x = std::move(x_new);
    r = std::move(r_new);
    if (tiny) break;
    // Broyden's update: the secant condition J dx = r_new - r, where J dx = -r
    jac += r * dx.transpose() / dx.squaredNorm();
    lu.compute(jac);
    r_max = r_new_max;
    fresh = false;
  }
  return x.allFinite() && r.cwiseAbs().maxCoeff() <= 1e-6;
}

}  // namespace

Vec static_equilibrium(const Model& model, Data& data, const std::vector<std::shared_ptr<ForceElement>>& elements,
                       const Vec& q_ref, const std::vector<int>& flexible, const Vec3* ee_force, int ee_frame,
                       Mat* jacobian, const Vec* near) {
  if (flexible.empty()) return q_ref;
  Residual residual(model, data, elements, q_ref, flexible, ee_force, ee_frame);
  const auto n = static_cast<Eigen::Index>(flexible.size());
  Mat own;
  Mat& jac = jacobian != nullptr ? *jacobian : own;
  Vec x = Vec::Zero(n);
  if (near != nullptr && near->size() == model.nq && near->allFinite()) {
    const Vec step = pinocchio::difference(model, q_ref, *near);
    for (Eigen::Index i = 0; i < n; ++i) x[i] = step[flexible[static_cast<std::size_t>(i)]];
  }
  bool ok = newton(residual, x, jac);
  if (!ok && (near != nullptr || jacobian != nullptr)) {  // the hints misled it: from q_ref, Newton from scratch
    x.setZero();
    jac.resize(0, 0);
    ok = newton(residual, x, jac);
  }
  if (!ok) throw std::runtime_error("no static equilibrium near the given configuration");
  residual.configuration(x);
  return residual.q;
}

Mat static_stiffness(const Model& model, Data& data, const std::vector<std::shared_ptr<ForceElement>>& elements,
                     const std::vector<int>& flexible, const Vec& q, double step) {
  const Vec zeros = Vec::Zero(model.nv);
  Vec tau(model.nv), qq(model.nq), dq(model.nv);
  const auto nf = static_cast<Eigen::Index>(flexible.size());
  auto residual = [&](const Vec& at, Eigen::Ref<Vec> r) {
    rest_forces(model, data, elements, at, zeros, tau);
    const Vec& g = pinocchio::computeGeneralizedGravity(model, data, Eigen::Ref<const Vec>(at));
    for (Eigen::Index i = 0; i < nf; ++i) {
      const int f = flexible[static_cast<std::size_t>(i)];
      r[i] = g[f] - tau[f];
    }
  };
  Mat out(nf, model.nv);
  Vec plus(nf), minus(nf);
  for (Eigen::Index j = 0; j < model.nv; ++j) {
    dq.setZero();
    dq[j] = step;
    pinocchio::integrate(model, q, dq, qq);
    residual(qq, plus);
    dq[j] = -step;
    pinocchio::integrate(model, q, dq, qq);
    residual(qq, minus);
    out.col(j) = (plus - minus) / (2.0 * step);
  }
  return out;
}

}  // namespace fbmm
