/* pinocchio behind the C interface of robot_dynamics.h. Header-only use of pinocchio:
 * the FMU links only libstdc++/libm/libc at run time. */
#include "robot_dynamics.h"

#include <cstdio>
#include <new>

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/crba.hpp>

namespace pin = pinocchio;

struct RobotDynamics {
    pin::Model model;
    pin::Data data;
    Eigen::MatrixXd Mfree;  /* workspace of rd_forward_locked */
    Eigen::VectorXd rhs;
    explicit RobotDynamics(const pin::Model &m) : model(m), data(m) {}
};

extern "C" RobotDynamics *rd_create(int n, const int *parent, const int *type,
                                    const double *axis, const double *origin,
                                    const double *inertia, const double *armature,
                                    const double *gravity, char *error, int len) {
    try {
        pin::Model model;
        for (int j = 0; j < n; j++) {
            if (parent[j] < -1 || parent[j] >= j) {
                std::snprintf(error, len, "joint %d: parent %d must be -1 or a joint before it",
                              j + 1, parent[j] + 1);
                return nullptr;
            }
            Eigen::Vector3d ax(axis[3 * j], axis[3 * j + 1], axis[3 * j + 2]);
            if (ax.norm() < 1e-12) {
                std::snprintf(error, len, "joint %d: the axis is zero", j + 1);
                return nullptr;
            }
            ax.normalize();
            const double *o = origin + 6 * j;
            /* URDF's rpy: R = Rz(yaw) Ry(pitch) Rx(roll) */
            const Eigen::Matrix3d R =
                (Eigen::AngleAxisd(o[5], Eigen::Vector3d::UnitZ()) *
                 Eigen::AngleAxisd(o[4], Eigen::Vector3d::UnitY()) *
                 Eigen::AngleAxisd(o[3], Eigen::Vector3d::UnitX())).toRotationMatrix();
            pin::SE3 placement(R, Eigen::Vector3d(o[0], o[1], o[2]));
            const double *in = inertia + 10 * j;
            if (!(in[0] >= 0)) {
                std::snprintf(error, len, "joint %d: negative mass", j + 1);
                return nullptr;
            }
            Eigen::Matrix3d I;
            I << in[4], in[5], in[7],
                 in[5], in[6], in[8],
                 in[7], in[8], in[9];
            pin::Inertia body(in[0], Eigen::Vector3d(in[1], in[2], in[3]), I);
            pin::JointIndex id;
            const pin::JointIndex p = (pin::JointIndex)(parent[j] + 1);
            char name[32];
            std::snprintf(name, sizeof name, "joint%d", j + 1);
            if (type[j] == RD_REVOLUTE)
                id = model.addJoint(p, pin::JointModelRevoluteUnaligned(ax), placement, name);
            else if (type[j] == RD_PRISMATIC)
                id = model.addJoint(p, pin::JointModelPrismaticUnaligned(ax), placement, name);
            else {
                std::snprintf(error, len, "joint %d: unknown joint type %d", j + 1, type[j]);
                return nullptr;
            }
            model.appendBodyToJoint(id, body);
            model.armature[j] = armature[j];
        }
        model.gravity.linear(Eigen::Vector3d(gravity[0], gravity[1], gravity[2]));
        RobotDynamics *rd = new (std::nothrow) RobotDynamics(model);
        if (!rd) std::snprintf(error, len, "out of memory");
        return rd;
    } catch (const std::exception &e) {
        std::snprintf(error, len, "pinocchio: %s", e.what());
        return nullptr;
    }
}

extern "C" void rd_free(RobotDynamics *rd) { delete rd; }

extern "C" void rd_forward(RobotDynamics *rd, const double *q, const double *qd,
                           const double *tau, double *qdd) {
    const int n = rd->model.nv;
    pin::aba(rd->model, rd->data, Eigen::Map<const Eigen::VectorXd>(q, n),
             Eigen::Map<const Eigen::VectorXd>(qd, n), Eigen::Map<const Eigen::VectorXd>(tau, n));
    Eigen::Map<Eigen::VectorXd>(qdd, n) = rd->data.ddq;
}

extern "C" void rd_forward_locked(RobotDynamics *rd, const double *q, const double *qd,
                                  const double *tau, const int *locked, double *qdd) {
    const int n = rd->model.nv;
    Eigen::Map<const Eigen::VectorXd> Q(q, n), V(qd, n), T(tau, n);
    /* bias = C qd + g with the locked joints' velocities already zero (the caller's job) */
    const Eigen::VectorXd bias = pin::rnea(rd->model, rd->data, Q, V, Eigen::VectorXd::Zero(n));
    pin::crba(rd->model, rd->data, Q);
    rd->data.M.triangularView<Eigen::StrictlyLower>() =
        rd->data.M.transpose().triangularView<Eigen::StrictlyLower>();
    int nf = 0;
    int idx[64];
    for (int j = 0; j < n && nf < 64; j++)
        if (!locked[j]) idx[nf++] = j;
    rd->Mfree.resize(nf, nf);
    rd->rhs.resize(nf);
    for (int a = 0; a < nf; a++) {
        rd->rhs[a] = T[idx[a]] - bias[idx[a]];
        for (int b = 0; b < nf; b++) rd->Mfree(a, b) = rd->data.M(idx[a], idx[b]);
    }
    const Eigen::VectorXd x = rd->Mfree.ldlt().solve(rd->rhs);
    for (int j = 0; j < n; j++) qdd[j] = 0.0;
    for (int a = 0; a < nf; a++) qdd[idx[a]] = x[a];
}

extern "C" void rd_inverse(RobotDynamics *rd, const double *q, const double *qd,
                           const double *qdd, double *tau) {
    const int n = rd->model.nv;
    pin::rnea(rd->model, rd->data, Eigen::Map<const Eigen::VectorXd>(q, n),
              Eigen::Map<const Eigen::VectorXd>(qd, n), Eigen::Map<const Eigen::VectorXd>(qdd, n));
    Eigen::Map<Eigen::VectorXd>(tau, n) = rd->data.tau;
}
