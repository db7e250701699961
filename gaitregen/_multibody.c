/* The per-sample kernels of gaitregen/multibody.py's VectorizedMultiBody, compiled: the whole-body
 * COM and the centroidal momentum [P, L about the COM] of COMAN with an upright pelvis, the
 * waist, torso and arms rigid on it, and two six-joint leg chains from the leg IK angles. Loaded
 * by gaitregen/multibody.py, which documents the constants' layout (see _constants there);
 * tests/test_multibody.py checks it against the numpy path and Pinocchio.
 *
 * Same formulas as VectorizedMultiBody._chains / zmp_in_world (forward kinematics from the joint
 * placements, velocities propagated down the chains), sample by sample; only the order of some
 * sums differs (round-off, about 1e-16 m). The *_ik entry points also solve the leg IK
 * (gaitregen/ik.py's legs_ik_upright_flat) in C: the joints' cosines and sines follow
 * algebraically from the IK's intermediate quantities (no cos/sin calls; round-off, about
 * 1e-16, against numpy's cos/sin of the angles).
 *
 * Units: SI throughout (m, s, rad, kg). Arrays are C-contiguous doubles:
 *   pelvis, left and right ankle (n, 3) [m]; angles (6, 2, n) [rad] (joint, leg, sample) and
 *   their cosines and sines (same layout); com (n, 3) [m];
 *   momentum (n, 6) [kg m/s, kg m^2/s].
 */
#include <math.h>

#define NJOINT 6
#define NLEG 2

/* constants (doubles): total mass, rigid-body mass, rigid-body COM (3) in the pelvis frame,
 * then per leg and joint (leg-major): placement (3), mass, lever (3), inertia (9, row-major):
 * 16 doubles each */
enum { C_MASS = 0, C_RIGID_MASS = 1, C_RIGID_COM = 2, C_BODIES = 5, C_BODY = 16 };
enum { B_PLACEMENT = 0, B_MASS = 3, B_LEVER = 4, B_INERTIA = 7 };
/* leg IK constants (doubles): hip offset along the pelvis y axis (left leg; the right's is its
 * negative), thigh and shank lengths [m] (gaitregen/model.py) */
enum { IK_HIP_OFFSET = 0, IK_THIGH = 1, IK_SHANK = 2 };

static const double* body(const double* constants, int leg, int k) {
  return constants + C_BODIES + (leg * NJOINT + k) * C_BODY;
}

/* r = R v for R row-major 3x3 */
static void apply(const double R[9], const double v[3], double r[3]) {
  for (int i = 0; i < 3; i++) r[i] = R[3 * i] * v[0] + R[3 * i + 1] * v[1] + R[3 * i + 2] * v[2];
}

static void cross(const double a[3], const double b[3], double r[3]) {
  r[0] = a[1] * b[2] - a[2] * b[1];
  r[1] = a[2] * b[0] - a[0] * b[2];
  r[2] = a[0] * b[1] - a[1] * b[0];
}

/* R = R R_axis(angle), in place (multibody.py's _rotated) */
static void rotate(double R[9], int axis, double c, double s) {
  int i = (axis + 1) % 3, j = (axis + 2) % 3;
  for (int row = 0; row < 3; row++) {
    double ri = R[3 * row + i], rj = R[3 * row + j];
    R[3 * row + i] = c * ri + s * rj;
    R[3 * row + j] = c * rj - s * ri;
  }
}

/* rate [1/s] of samples x[0], x[stride], ... (count of them) spaced dt at sample i: central
 * differences, one-sided at the ends, zero for one sample (multibody.py's _central_difference) */
static double rate(const double* x, int stride, int count, int i, double dt) {
  if (count < 2) return 0.0;
  if (i == 0) return (x[stride] - x[0]) / dt;
  if (i == count - 1) return (x[i * stride] - x[(i - 1) * stride]) / dt;
  return (x[(i + 1) * stride] - x[(i - 1) * stride]) / (2 * dt);
}

/* Whole-body COM (3) [m] of one sample: pelvis p0 (3) [m]; the joints' cosines and sines at
 * cosines[(k * NLEG + leg) * stride] (joint k, leg). */
static void sample_com(const int* axes, const double* constants, const double* p0,
                       const double* cosines, const double* sines, int stride, double com[3]) {
  const double mass = constants[C_MASS], rigid_mass = constants[C_RIGID_MASS];
  double first[3];
  for (int a = 0; a < 3; a++) first[a] = rigid_mass * (p0[a] + constants[C_RIGID_COM + a]);
  for (int leg = 0; leg < NLEG; leg++) {
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, p[3] = {p0[0], p0[1], p0[2]};
    for (int k = 0; k < NJOINT; k++) {
      const double* b = body(constants, leg, k);
      double offset[3], lever[3];
      apply(R, b + B_PLACEMENT, offset);
      for (int a = 0; a < 3; a++) p[a] += offset[a];
      int at = (k * NLEG + leg) * stride;
      rotate(R, axes[k], cosines[at], sines[at]);
      apply(R, b + B_LEVER, lever);
      for (int a = 0; a < 3; a++) first[a] += b[B_MASS] * (p[a] + lever[a]);
    }
  }
  for (int a = 0; a < 3; a++) com[a] = first[a] / mass;
}

/* Whole-body COM (n, 3) [m] for n samples. */
void gr_mb_com(int n, const int* axes, const double* constants, const double* pelvis,
               const double* cosines, const double* sines, double* com) {
  for (int s = 0; s < n; s++)
    sample_com(axes, constants, pelvis + 3 * s, cosines + s, sines + s, n, com + 3 * s);
}

/* sqrt(1 - x^2) for x in [-1, 1], as (1 - x)(1 + x): exact factors near |x| = 1 */
static double cofactor(double x) { return sqrt((1.0 - x) * (1.0 + x)); }

/* sqrt(x^2 + y^2): hypot without its overflow guard (lengths in metres, products of sines) */
static double norm2(double x, double y) { return sqrt(x * x + y * y); }

/* cos, sin of atan2(y, x): (x, y) / |(x, y)|, and (1, 0) for atan2(0, 0) = 0 */
static void direction(double y, double x, double* c, double* s) {
  double h = norm2(x, y);
  if (h == 0.0) {
    *c = 1.0, *s = 0.0;
  } else {
    *c = x / h, *s = y / h;
  }
}

/* np.clip(x, -1, 1) (NaN passes through) */
static double clip1(double x) { return x > 1.0 ? 1.0 : (x < -1.0 ? -1.0 : x); }

/* Leg IK of gaitregen/ik.py's legs_ik_upright_flat (upright pelvis, flat feet) for one leg,
 * r = hip centre - ankle [m], without the angles: their cosines c[k] and sines s[k] (joint
 * order hip pitch, hip roll, hip yaw, knee, ankle roll, ankle pitch), from the formulas'
 * intermediate quantities (the clips as in ik.py, so unreachable samples agree too). ik:
 * thigh length a, shank length b [m]. */
static void leg_ik(const double* ik, double rx, double ry, double rz, double c[NJOINT],
                   double s[NJOINT]) {
  const double a = ik[IK_THIGH], b = ik[IK_SHANK];
  /* knee = acos(clip(cos_knee)) in [0, pi] */
  double ck = clip1((rx * rx + ry * ry + rz * rz - a * a - b * b) / (2.0 * a * b));
  double sk = cofactor(ck);
  /* ankle pitch = atan2(rz, rx) - acos(clip(-a sin(knee) / hypot(rx, rz))) */
  double cb, sb;
  direction(rz, rx, &cb, &sb);
  double cc = clip1(-a * sk / norm2(rx, rz)), sc = cofactor(cc);
  double cp = cb * cc + sb * sc, sp = sb * cc - cb * sc;
  /* ankle roll = atan2(ry, -sin(pitch) rx + cos(pitch) rz) */
  double cr, sr;
  direction(ry, -sp * rx + cp * rz, &cr, &sr);
  /* hip pitch, roll, yaw from the thigh rotation Ry(-pitch) Rx(-roll) Ry(-knee) */
  direction(-sp * cr * ck - cp * sk, cp * cr * ck - sp * sk, &c[0], &s[0]);
  s[1] = clip1(-(sr * ck));
  c[1] = cofactor(s[1]);
  direction(sr * sk, cr, &c[2], &s[2]);
  c[3] = ck, s[3] = sk;
  c[4] = cr, s[4] = sr;
  c[5] = cp, s[5] = sp;
}

/* The leg IK of n samples from pelvis, left and right ankle positions (n, 3) each [m]: cosines
 * and sines (6, 2, n) (joint, leg, sample), and, unless angles is NULL, the angles [rad] (same
 * layout) as atan2(sin, cos). */
void gr_mb_ik(int n, const double* ik, const double* pelvis, const double* left,
              const double* right, double* angles, double* cosines, double* sines) {
  for (int s = 0; s < n; s++) {
    const double* p = pelvis + 3 * s;
    for (int leg = 0; leg < NLEG; leg++) {
      const double* ankle = (leg == 0 ? left : right) + 3 * s;
      double offset = leg == 0 ? ik[IK_HIP_OFFSET] : -ik[IK_HIP_OFFSET], c[NJOINT], sn[NJOINT];
      leg_ik(ik, p[0] - ankle[0], p[1] + offset - ankle[1], p[2] - ankle[2], c, sn);
      for (int k = 0; k < NJOINT; k++) {
        int at = (k * NLEG + leg) * n + s;
        cosines[at] = c[k], sines[at] = sn[k];
        if (angles) angles[at] = atan2(sn[k], c[k]);
      }
    }
  }
}

/* Whole-body COM (n, 3) [m] for n samples from pelvis, left and right ankle positions (n, 3)
 * each [m]: the leg IK (gr_mb_ik's cosines and sines) and gr_mb_com, sample by sample. */
void gr_mb_com_ik(int n, const int* axes, const double* constants, const double* ik,
                  const double* pelvis, const double* left, const double* right, double* com) {
  for (int s = 0; s < n; s++) {
    const double* p = pelvis + 3 * s;
    double c[NJOINT * NLEG], sn[NJOINT * NLEG];   /* (joint, leg) */
    for (int leg = 0; leg < NLEG; leg++) {
      const double* ankle = (leg == 0 ? left : right) + 3 * s;
      double offset = leg == 0 ? ik[IK_HIP_OFFSET] : -ik[IK_HIP_OFFSET], cl[NJOINT], sl[NJOINT];
      leg_ik(ik, p[0] - ankle[0], p[1] + offset - ankle[1], p[2] - ankle[2], cl, sl);
      for (int k = 0; k < NJOINT; k++) c[k * NLEG + leg] = cl[k], sn[k * NLEG + leg] = sl[k];
    }
    sample_com(axes, constants, p, c, sn, 1, com + 3 * s);
  }
}

/* Whole-body COM (n, 3) [m] and centroidal momentum (n, 6) [P, L about the COM] for n samples
 * spaced dt [s], velocities from central differences of the pelvis positions and angles. */
void gr_mb_momentum(int n, double dt, const int* axes, const double* constants,
                    const double* pelvis, const double* angles, const double* cosines,
                    const double* sines, double* com, double* momentum) {
  const double mass = constants[C_MASS], rigid_mass = constants[C_RIGID_MASS];
  double body_com[NLEG][NJOINT][3], body_velocity[NLEG][NJOINT][3];
  double body_rotation[NLEG][NJOINT][9], body_angular[NLEG][NJOINT][3];
  for (int s = 0; s < n; s++) {
    const double* p0 = pelvis + 3 * s;
    double v0[3], rigid_com[3], first[3], linear[3];
    for (int a = 0; a < 3; a++) {
      v0[a] = rate(pelvis + a, 3, n, s, dt);
      rigid_com[a] = p0[a] + constants[C_RIGID_COM + a];
      first[a] = rigid_mass * rigid_com[a];
      linear[a] = rigid_mass * v0[a];
    }
    for (int leg = 0; leg < NLEG; leg++) {
      double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, p[3], v[3], w[3] = {0, 0, 0};
      for (int a = 0; a < 3; a++) p[a] = p0[a], v[a] = v0[a];
      for (int k = 0; k < NJOINT; k++) {
        const double* b = body(constants, leg, k);
        int row = (k * NLEG + leg) * n;
        const double* q = angles + row;
        double offset[3], lever[3], turn[3];
        apply(R, b + B_PLACEMENT, offset);
        for (int a = 0; a < 3; a++) p[a] += offset[a];
        if (k > 0) {
          cross(w, offset, turn);
          for (int a = 0; a < 3; a++) v[a] += turn[a];
        }
        rotate(R, axes[k], cosines[row + s], sines[row + s]);
        apply(R, b + B_LEVER, lever);
        double qd = rate(q, 1, n, s, dt);
        for (int a = 0; a < 3; a++) w[a] += R[3 * a + axes[k]] * qd;
        cross(w, lever, turn);
        for (int a = 0; a < 3; a++) {
          body_com[leg][k][a] = p[a] + lever[a];
          body_velocity[leg][k][a] = v[a] + turn[a];
          body_angular[leg][k][a] = w[a];
          first[a] += b[B_MASS] * body_com[leg][k][a];
          linear[a] += b[B_MASS] * body_velocity[leg][k][a];
        }
        for (int a = 0; a < 9; a++) body_rotation[leg][k][a] = R[a];
      }
    }
    double c[3], relative[3], angular[3];
    for (int a = 0; a < 3; a++) {
      c[a] = first[a] / mass;
      relative[a] = rigid_com[a] - c[a];
    }
    cross(relative, v0, angular);
    for (int a = 0; a < 3; a++) angular[a] *= rigid_mass;
    for (int leg = 0; leg < NLEG; leg++) {
      for (int k = 0; k < NJOINT; k++) {
        const double* b = body(constants, leg, k);
        const double* Rk = body_rotation[leg][k];
        const double* w = body_angular[leg][k];
        double local[3], spin[3], world[3], orbit[3];
        for (int a = 0; a < 3; a++)   /* R^T w */
          local[a] = Rk[a] * w[0] + Rk[3 + a] * w[1] + Rk[6 + a] * w[2];
        apply(b + B_INERTIA, local, spin);
        apply(Rk, spin, world);
        for (int a = 0; a < 3; a++) relative[a] = body_com[leg][k][a] - c[a];
        cross(relative, body_velocity[leg][k], orbit);
        for (int a = 0; a < 3; a++) angular[a] += b[B_MASS] * orbit[a] + world[a];
      }
    }
    for (int a = 0; a < 3; a++) {
      com[3 * s + a] = c[a];
      momentum[6 * s + a] = linear[a];
      momentum[6 * s + 3 + a] = angular[a];
    }
  }
}

/* gr_mb_momentum from pelvis, left and right ankle positions (n, 3) each [m]: gr_mb_ik into the
 * caller's scratch arrays angles, cosines, sines (12 n doubles each), then gr_mb_momentum. */
void gr_mb_momentum_ik(int n, double dt, const int* axes, const double* constants,
                       const double* ik, const double* pelvis, const double* left,
                       const double* right, double* angles, double* cosines, double* sines,
                       double* com, double* momentum) {
  gr_mb_ik(n, ik, pelvis, left, right, angles, cosines, sines);
  gr_mb_momentum(n, dt, axes, constants, pelvis, angles, cosines, sines, com, momentum);
}
