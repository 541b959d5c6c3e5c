// Sub-problem (26) of the UR10 experiment as a native crocoddyl problem, and the arithmetic
// floor of one iteration on it (benchmark-only; built by benchmarks/crocoddyl_native.py).
//
// The model (25) is qddot = M(q)^-1 u: pinocchio's ABA at zero velocity on a model with
// gravity off and the rotors' reflected inertia as armature, so neither C nor G enters. It is a small
// DifferentialActionModel in C++; state, costs, Euler integrator, shooting problem and the
// solvers are stock crocoddyl, so nothing calls back into Python.
//
// Usage: ur10_peer INPUT OUTPUT_US. INPUT holds "key value..." lines (see read_input);
// the result is printed as one JSON object, the solver's inputs are written to OUTPUT_US
// (one knot per line) for the caller to cost on its own map.

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization/model.hpp>

#include <crocoddyl/core/activations/weighted-quadratic.hpp>
#include <crocoddyl/core/costs/cost-sum.hpp>
#include <crocoddyl/core/costs/residual.hpp>
#include <crocoddyl/core/diff-action-base.hpp>
#include <crocoddyl/core/integrator/euler.hpp>
#include <crocoddyl/core/optctrl/shooting.hpp>
#include <crocoddyl/core/residuals/control.hpp>
#include <crocoddyl/core/solvers/box-ddp.hpp>
#include <crocoddyl/core/solvers/box-fddp.hpp>
#include <crocoddyl/core/states/euclidean.hpp>
#include <crocoddyl/multibody/residuals/state.hpp>

namespace {

constexpr int kNv = 6;
constexpr int kNx = 12;
using Clock = std::chrono::steady_clock;
using Vector6 = Eigen::Matrix<double, kNv, 1>;
using Vector12 = Eigen::Matrix<double, kNx, 1>;
using Matrix6 = Eigen::Matrix<double, kNv, kNv>;
using Matrix12 = Eigen::Matrix<double, kNx, kNx>;
using Matrix12x6 = Eigen::Matrix<double, kNx, kNv>;
using Matrix6x12 = Eigen::Matrix<double, kNv, kNx>;

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

struct ComputedTorqueData;

// (25): xout = M(q)^-1 u; Fx = [d(M^-1 u)/dq, 0], Fu = M^-1.
class ComputedTorqueModel : public crocoddyl::DifferentialActionModelAbstract {
 public:
  ComputedTorqueModel(std::shared_ptr<crocoddyl::StateVector> state,
                      std::shared_ptr<crocoddyl::CostModelSum> costs, const pinocchio::Model& model)
      : crocoddyl::DifferentialActionModelAbstract(state, kNv, costs->get_nr()),
        costs_(std::move(costs)),
        model_(model) {}

  void calc(const std::shared_ptr<crocoddyl::DifferentialActionDataAbstract>& data,
            const Eigen::Ref<const Eigen::VectorXd>& x, const Eigen::Ref<const Eigen::VectorXd>& u) override;
  void calc(const std::shared_ptr<crocoddyl::DifferentialActionDataAbstract>& data,
            const Eigen::Ref<const Eigen::VectorXd>& x) override;
  void calcDiff(const std::shared_ptr<crocoddyl::DifferentialActionDataAbstract>& data,
                const Eigen::Ref<const Eigen::VectorXd>& x, const Eigen::Ref<const Eigen::VectorXd>& u) override;
  void calcDiff(const std::shared_ptr<crocoddyl::DifferentialActionDataAbstract>& data,
                const Eigen::Ref<const Eigen::VectorXd>& x) override;
  std::shared_ptr<crocoddyl::DifferentialActionDataAbstract> createData() override;
  std::shared_ptr<crocoddyl::DifferentialActionModelBase> cloneAsDouble() const override {
    return std::make_shared<ComputedTorqueModel>(*this);
  }
  std::shared_ptr<crocoddyl::DifferentialActionModelBase> cloneAsFloat() const override {
    throw std::runtime_error("the UR10 peer's model is double only");
  }

  const std::shared_ptr<crocoddyl::CostModelSum>& costs() const { return costs_; }
  const pinocchio::Model& model() const { return model_; }

 private:
  std::shared_ptr<crocoddyl::CostModelSum> costs_;
  const pinocchio::Model& model_;
};

struct ComputedTorqueData : public crocoddyl::DifferentialActionDataAbstract {
  EIGEN_MAKE_ALIGNED_OPERATOR_NEW
  explicit ComputedTorqueData(ComputedTorqueModel* model)
      : crocoddyl::DifferentialActionDataAbstract(
            static_cast<crocoddyl::DifferentialActionModelAbstract*>(model)),
        pinocchio(model->model()),
        costs(model->costs()->createData(&collector)),
        zero(Eigen::VectorXd::Zero(kNv)),
        ddq_dv(Eigen::MatrixXd::Zero(kNv, kNv)),
        minv(Eigen::MatrixXd::Zero(kNv, kNv)) {
    costs->shareMemory(this);
  }

  pinocchio::Data pinocchio;
  crocoddyl::DataCollectorAbstract collector;
  std::shared_ptr<crocoddyl::CostDataSum> costs;
  Eigen::VectorXd zero;
  Eigen::MatrixXd ddq_dv;
  Eigen::MatrixXd minv;
};

void ComputedTorqueModel::calc(const std::shared_ptr<crocoddyl::DifferentialActionDataAbstract>& data,
                               const Eigen::Ref<const Eigen::VectorXd>& x,
                               const Eigen::Ref<const Eigen::VectorXd>& u) {
  auto* d = static_cast<ComputedTorqueData*>(data.get());
  d->xout = pinocchio::aba(model_, d->pinocchio, x.head<kNv>(), d->zero, u);
  costs_->calc(d->costs, x, u);
  d->cost = d->costs->cost;
}

void ComputedTorqueModel::calc(const std::shared_ptr<crocoddyl::DifferentialActionDataAbstract>& data,
                               const Eigen::Ref<const Eigen::VectorXd>& x) {
  auto* d = static_cast<ComputedTorqueData*>(data.get());
  costs_->calc(d->costs, x);
  d->cost = d->costs->cost;
}

void ComputedTorqueModel::calcDiff(const std::shared_ptr<crocoddyl::DifferentialActionDataAbstract>& data,
                                   const Eigen::Ref<const Eigen::VectorXd>& x,
                                   const Eigen::Ref<const Eigen::VectorXd>& u) {
  auto* d = static_cast<ComputedTorqueData*>(data.get());
  pinocchio::computeABADerivatives(model_, d->pinocchio, x.head<kNv>(), d->zero, u, d->Fx.leftCols(kNv),
                                   d->ddq_dv, d->minv);
  d->Fx.rightCols(kNv).setZero();  // no velocity dependence in (25)
  d->minv.triangularView<Eigen::StrictlyLower>() = d->minv.transpose();  // pinocchio fills the upper part
  d->Fu = d->minv;
  costs_->calcDiff(d->costs, x, u);
}

void ComputedTorqueModel::calcDiff(const std::shared_ptr<crocoddyl::DifferentialActionDataAbstract>& data,
                                   const Eigen::Ref<const Eigen::VectorXd>& x) {
  auto* d = static_cast<ComputedTorqueData*>(data.get());
  costs_->calcDiff(d->costs, x);
}

std::shared_ptr<crocoddyl::DifferentialActionDataAbstract> ComputedTorqueModel::createData() {
  return std::allocate_shared<ComputedTorqueData>(Eigen::aligned_allocator<ComputedTorqueData>(), this);
}

// ---------------------------------------------------------------------------------------------
// Input and output.

using Input = std::map<std::string, std::vector<std::string>>;

Input read_input(const std::string& path) {
  std::ifstream file(path);
  if (!file) throw std::runtime_error("cannot read " + path);
  Input input;
  std::string line;
  while (std::getline(file, line)) {
    std::istringstream words(line);
    std::string key, word;
    if (!(words >> key)) continue;
    auto& values = input[key];
    while (words >> word) values.push_back(word);
  }
  return input;
}

const std::vector<std::string>& field(const Input& input, const std::string& key) {
  auto found = input.find(key);
  if (found == input.end()) throw std::runtime_error("input has no '" + key + "'");
  return found->second;
}

Eigen::VectorXd vector_field(const Input& input, const std::string& key, int size) {
  const auto& words = field(input, key);
  if (static_cast<int>(words.size()) != size)
    throw std::runtime_error("'" + key + "' needs " + std::to_string(size) + " numbers");
  Eigen::VectorXd out(size);
  for (int i = 0; i < size; ++i) out[i] = std::stod(words[i]);
  return out;
}

double number_field(const Input& input, const std::string& key) { return vector_field(input, key, 1)[0]; }

std::vector<Eigen::VectorXd> read_inputs(const std::string& path, std::size_t knots) {
  std::ifstream file(path);
  if (!file) throw std::runtime_error("cannot read " + path);
  std::vector<Eigen::VectorXd> us(knots, Eigen::VectorXd::Zero(kNv));
  for (auto& u : us)
    for (int i = 0; i < kNv; ++i)
      if (!(file >> u[i])) throw std::runtime_error(path + " has fewer than the knots' inputs");
  return us;
}

double median(std::vector<double> values) {
  std::sort(values.begin(), values.end());
  const std::size_t n = values.size();
  return n % 2 ? values[n / 2] : 0.5 * (values[n / 2 - 1] + values[n / 2]);
}

class Trace : public crocoddyl::CallbackAbstract {
 public:
  explicit Trace(Clock::time_point start) : start_(start) {}
  void operator()(crocoddyl::SolverAbstract& solver) override {
    points.push_back({static_cast<double>(solver.get_iter()), solver.get_cost(), seconds_since(start_)});
  }
  std::vector<std::array<double, 3>> points;

 private:
  Clock::time_point start_;
};

// ---------------------------------------------------------------------------------------------
// The floor: the least arithmetic one iteration of a Riccati-type method needs on this problem,
// with fixed-size Eigen blocks and no framework: pinocchio's ABA derivatives and the semi-implicit
// Euler Jacobians, an unconstrained 12 x 12 / 6 x 6 Riccati pass, one ABA roll-out.

struct Floor {
  double derivatives = 0, backward = 0, forward = 0;
};

Floor time_floor(const pinocchio::Model& model, const std::vector<Eigen::VectorXd>& xs,
                 const std::vector<Eigen::VectorXd>& us, double h, const Eigen::VectorXd& wu,
                 const Eigen::VectorXd& wx, const Eigen::VectorXd& target, int repeats) {
  const std::size_t knots = us.size();
  pinocchio::Data data(model);
  const Eigen::VectorXd zero = Eigen::VectorXd::Zero(kNv);
  Eigen::MatrixXd ddq_dq(kNv, kNv), ddq_dv(kNv, kNv), minv(kNv, kNv);
  std::vector<Matrix12, Eigen::aligned_allocator<Matrix12>> A(knots);
  std::vector<Matrix12x6, Eigen::aligned_allocator<Matrix12x6>> B(knots);
  std::vector<Matrix6x12, Eigen::aligned_allocator<Matrix6x12>> K(knots);
  std::vector<Vector6, Eigen::aligned_allocator<Vector6>> k(knots);
  const Matrix6 luu = (2.0 * h * wu).asDiagonal();
  std::vector<double> t_derivatives, t_backward, t_forward;
  volatile double sink = 0;
  for (int repeat = 0; repeat < repeats; ++repeat) {
    auto start = Clock::now();
    for (std::size_t i = 0; i < knots; ++i) {
      pinocchio::computeABADerivatives(model, data, xs[i].head<kNv>(), zero, us[i], ddq_dq, ddq_dv, minv);
      minv.triangularView<Eigen::StrictlyLower>() = minv.transpose();
      // q+ = q + h v+, v+ = v + h a(q, u)
      A[i].setIdentity();
      A[i].topLeftCorner<kNv, kNv>().noalias() += h * h * ddq_dq;
      A[i].topRightCorner<kNv, kNv>().diagonal().setConstant(h);
      A[i].bottomLeftCorner<kNv, kNv>() = h * ddq_dq;
      B[i].topRows<kNv>() = h * h * minv;
      B[i].bottomRows<kNv>() = h * minv;
    }
    t_derivatives.push_back(seconds_since(start));

    start = Clock::now();
    Matrix12 V = (2.0 * wx).asDiagonal();
    Vector12 v = V * (xs[knots] - target);
    for (std::size_t i = knots; i-- > 0;) {
      const Matrix12x6 VB = V * B[i];
      const Matrix12 VA = V * A[i];
      Matrix6 quu = luu;
      quu.noalias() += B[i].transpose() * VB;
      const Matrix6x12 qux = VB.transpose() * A[i];
      const Vector6 qu = luu * us[i] + B[i].transpose() * v;
      const Vector12 qx = A[i].transpose() * v;
      Eigen::LLT<Matrix6> llt(quu);
      K[i] = -llt.solve(qux);
      k[i] = -llt.solve(qu);
      Matrix12 next = A[i].transpose() * VA;
      next.noalias() += qux.transpose() * K[i];
      V = 0.5 * (next + next.transpose());
      v = qx + qux.transpose() * k[i];
    }
    t_backward.push_back(seconds_since(start));

    start = Clock::now();
    Vector12 x = xs[0];
    Eigen::VectorXd u(kNv), a(kNv);
    for (std::size_t i = 0; i < knots; ++i) {
      u = us[i] + k[i] + K[i] * (x - xs[i]);
      a = pinocchio::aba(model, data, x.head<kNv>(), zero, u);
      x.tail<kNv>() += h * a;
      x.head<kNv>() += h * x.tail<kNv>();
    }
    t_forward.push_back(seconds_since(start));
    sink = sink + x.sum();
  }
  return {median(t_derivatives), median(t_backward), median(t_forward)};
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::cerr << "usage: " << argv[0] << " INPUT OUTPUT_US\n";
    return 2;
  }
  try {
    const Input input = read_input(argv[1]);
    pinocchio::Model model;  // saved by the caller: the URDF's, gravity off, the rotors as armature
    model.loadFromBinary(field(input, "model").at(0));
    const auto knots = static_cast<std::size_t>(number_field(input, "knots"));
    const double h = number_field(input, "time_step");
    const Eigen::VectorXd x0 = vector_field(input, "start", kNx);
    const Eigen::VectorXd target = vector_field(input, "target", kNx);
    const Eigen::VectorXd wx = vector_field(input, "state_weights", kNx);
    const Eigen::VectorXd wu = vector_field(input, "input_weights", kNv);
    const Eigen::VectorXd u_max = vector_field(input, "input_bound", kNv);
    const std::string solver_name = field(input, "solver").at(0);
    const int threads = static_cast<int>(number_field(input, "threads"));
    const auto max_iterations = static_cast<std::size_t>(number_field(input, "max_iterations"));
    const int floor_repeats = static_cast<int>(number_field(input, "floor_repeats"));

    auto state = std::make_shared<crocoddyl::StateVector>(kNx);
    auto running = std::make_shared<crocoddyl::CostModelSum>(state, kNv);
    running->addCost("u",
                     std::make_shared<crocoddyl::CostModelResidual>(
                         state, std::make_shared<crocoddyl::ActivationModelWeightedQuad>(2.0 * wu),
                         std::make_shared<crocoddyl::ResidualModelControl>(state, kNv)),
                     1.0);
    auto terminal = std::make_shared<crocoddyl::CostModelSum>(state, kNv);
    terminal->addCost("x",
                      std::make_shared<crocoddyl::CostModelResidual>(
                          state, std::make_shared<crocoddyl::ActivationModelWeightedQuad>(2.0 * wx),
                          std::make_shared<crocoddyl::ResidualModelState>(state, target, kNv)),
                      1.0);
    auto run = std::make_shared<crocoddyl::IntegratedActionModelEuler>(
        std::make_shared<ComputedTorqueModel>(state, running, model), h);
    run->set_u_lb(-u_max);
    run->set_u_ub(u_max);
    auto end = std::make_shared<crocoddyl::IntegratedActionModelEuler>(
        std::make_shared<ComputedTorqueModel>(state, terminal, model), 0.0);
    std::vector<std::shared_ptr<crocoddyl::ActionModelAbstract>> models(knots, run);
    auto problem = std::make_shared<crocoddyl::ShootingProblem>(x0, models, end);
    problem->set_nthreads(threads);

    std::shared_ptr<crocoddyl::SolverDDP> solver;
    if (solver_name == "box_fddp") {
      solver = std::make_shared<crocoddyl::SolverBoxFDDP>(problem);
    } else if (solver_name == "box_ddp") {
      solver = std::make_shared<crocoddyl::SolverBoxDDP>(problem);
    } else {
      throw std::runtime_error("solver must be box_fddp or box_ddp, not '" + solver_name + "'");
    }
    std::vector<Eigen::VectorXd> us(knots, Eigen::VectorXd::Zero(kNv));
    std::vector<Eigen::VectorXd> xs(knots + 1, x0);
    bool feasible = false;
    if (input.count("initial_inputs")) {  // from given inputs: their roll-out, a feasible start
      us = read_inputs(field(input, "initial_inputs").at(0), knots);
      problem->rollout(us, xs);
      feasible = true;
    }
    // the cost of the start's roll-out, for the caller to check that both sides cost the same problem
    std::vector<Eigen::VectorXd> rolled(knots + 1, x0);
    problem->rollout(us, rolled);
    const double initial_cost = problem->calc(rolled, us);

    const auto start = Clock::now();
    auto trace = std::make_shared<Trace>(start);
    solver->setCallbacks({trace});
    const bool converged = solver->solve(xs, us, max_iterations, feasible);
    const double seconds = seconds_since(start);

    std::ofstream out_us(argv[2]);
    out_us << std::setprecision(17);
    for (const auto& u : solver->get_us()) out_us << u.transpose() << "\n";

    std::cout << std::setprecision(17) << "{\"solver\": \"" << solver_name << "\", \"threads\": "
              << problem->get_nthreads() << ", \"knots\": " << knots << ", \"initial_cost\": " << initial_cost
              << ", \"cost\": " << solver->get_cost()
              << ", \"iterations\": " << solver->get_iter() << ", \"seconds\": " << seconds
              << ", \"converged\": " << (converged ? "true" : "false") << ", \"trace\": [";
    for (std::size_t i = 0; i < trace->points.size(); ++i)
      std::cout << (i ? ", " : "") << "[" << trace->points[i][0] << ", " << trace->points[i][1] << ", "
                << trace->points[i][2] << "]";
    std::cout << "]";

    if (floor_repeats > 0) {
      // Where one iteration of crocoddyl's goes, at its solution: its derivatives
      // (calcDiff over the knots), its backward pass, one forward pass (a roll-out with
      // the cost), each the median of the repeats; and the floor at the same point.
      std::vector<double> t_diff, t_backward, t_forward;
      for (int repeat = 0; repeat < floor_repeats; ++repeat) {
        solver->setCandidate(solver->get_xs(), solver->get_us(), true);
        auto t0 = Clock::now();
        solver->calcDiff();
        t_diff.push_back(seconds_since(t0));
        t0 = Clock::now();
        solver->backwardPass();
        t_backward.push_back(seconds_since(t0));
        t0 = Clock::now();
        solver->forwardPass(1.0);
        t_forward.push_back(seconds_since(t0));
      }
      const Floor floor = time_floor(model, solver->get_xs(), solver->get_us(), h, wu, wx, target, floor_repeats);
      std::cout << ", \"phases\": {\"derivatives\": " << median(t_diff) << ", \"backward\": " << median(t_backward)
                << ", \"forward\": " << median(t_forward) << "}, \"floor\": {\"derivatives\": "
                << floor.derivatives << ", \"backward\": " << floor.backward << ", \"forward\": " << floor.forward
                << "}";
    }
    std::cout << "}" << std::endl;
  } catch (const std::exception& error) {
    std::cerr << "ur10_peer: " << error.what() << "\n";
    return 1;
  }
  return 0;
}
