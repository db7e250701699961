/* The per-sample kernels of gaitregen/multibody.py's VectorizedMultiBody, compiled: the whole-body
 * COM and the centroidal momentum [P, L about the COM] of COMAN with an upright pelvis, the
 * waist, torso and arms rigid on it, and two six-joint leg chains from the leg IK angles. Loaded
 * by gaitregen/multibody.py, which documents the constants' layout (see _constants there);
 * tests/test_multibody.py checks it against the numpy path and Pinocchio.
 *
 * Same formulas as VectorizedMultiBody._chains / zmp_in_world (forward kinematics from the joint
 * placements, velocities propagated down the chains), sample by sample; only the order of some
 * sums differs (round-off, about 1e-16 m), and the joint rates come from the angle between
 * neighbouring samples' directions rather than from differences of angles (angle_rates;
 * round-off, about 1e-16 rad, in the difference). The *_ik entry points also solve the leg IK
 * (gaitregen/ik.py's legs_ik_upright_flat) in C: the joints' cosines and sines follow
 * algebraically from the IK's intermediate quantities (no cos/sin calls; round-off, about
 * 1e-16, against numpy's cos/sin of the angles).
 *
 * Layout of the work: BLOCK consecutive samples at a time, every quantity of a block a lane
 * array (one double per sample), so that each operation is a loop over the lanes, which the
 * compiler turns into vector instructions (SSE2, or AVX2 / AVX-512 where the CPU has them: the
 * exported functions are built for each, chosen at load time; -fno-math-errno lets sqrt be the
 * vector instruction, which rounds as libm's does). Each lane does exactly the scalar
 * arithmetic of one sample, in the same order (no fused multiply-add, no reassociation): the
 * floats do not depend on the block size or the instruction set.
 *
 * Units: SI throughout (m, s, rad, kg). Arrays are C-contiguous doubles:
 *   pelvis, left and right ankle (n, 3) [m]; angles (6, 2, n) [rad] (joint, leg, sample) and
 *   their cosines and sines (same layout); com (n, 3) [m];
 *   momentum (n, 6) [kg m/s, kg m^2/s].
 */
#include <math.h>

#define NJOINT 6
#define NLEG 2
#ifndef BLOCK   /* (tests build it with -DBLOCK=1 -DGR_NO_CLONES -O0: the same floats) */
#define BLOCK 16  /* samples per block [samples] */
#endif

/* one build per instruction set, chosen at load time (an ifunc: GCC on x86-64 with glibc) */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__GLIBC__) \
    && !defined(GR_NO_CLONES)
#define EXPORT __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define EXPORT
#endif
#define INLINE static inline __attribute__((always_inline))

typedef double lane[BLOCK];   /* one quantity of the BLOCK samples of a block */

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

/* r = R v for R (9 lanes, row-major 3x3) and a constant v */
INLINE void apply(const lane R[9], const double v[3], lane r[3]) {
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < BLOCK; j++)
      r[i][j] = R[3 * i][j] * v[0] + R[3 * i + 1][j] * v[1] + R[3 * i + 2][j] * v[2];
}

INLINE void cross(const lane a[3], const lane b[3], lane r[3]) {
  for (int j = 0; j < BLOCK; j++) {
    r[0][j] = a[1][j] * b[2][j] - a[2][j] * b[1][j];
    r[1][j] = a[2][j] * b[0][j] - a[0][j] * b[2][j];
    r[2][j] = a[0][j] * b[1][j] - a[1][j] * b[0][j];
  }
}

/* R = R R_axis(angle), in place (multibody.py's _rotated) */
INLINE void rotate(lane R[9], int axis, const lane c, const lane s) {
  int i = (axis + 1) % 3, k = (axis + 2) % 3;
  for (int row = 0; row < 3; row++)
    for (int j = 0; j < BLOCK; j++) {
      double ri = R[3 * row + i][j], rk = R[3 * row + k][j];
      R[3 * row + i][j] = c[j] * ri + s[j] * rk;
      R[3 * row + k][j] = c[j] * rk - s[j] * ri;
    }
}

INLINE void identity(lane R[9]) {
  for (int a = 0; a < 9; a++)
    for (int j = 0; j < BLOCK; j++) R[a][j] = (a % 4 == 0) ? 1.0 : 0.0;
}

/* the sample of lane j of the block at s0: the last sample for the lanes past the end (their
 * results are computed and dropped) */
INLINE int sample_of(int s0, int j, int n) { return s0 + j < n ? s0 + j : n - 1; }

/* the samples a rate at sample i of n is taken between, and their time apart [s] (samples
 * spaced dt): central differences, one-sided at the ends (multibody.py's _central_difference,
 * numpy.gradient) */
INLINE void neighbours(int i, int n, double dt, int* after, int* before, double* step) {
  *after = i + 1 < n ? i + 1 : n - 1;
  *before = i > 0 ? i - 1 : 0;
  *step = (i == 0 || i == n - 1) ? dt : 2 * dt;
}

/* rates [1/s] at the block's samples of samples x[0], x[stride], ... (n of them) spaced dt,
 * between the neighbours(); zero for one sample */
INLINE void rates(const double* x, int stride, int n, int s0, double dt, lane out) {
  for (int j = 0; j < BLOCK; j++) {
    int after, before;
    double step;
    neighbours(sample_of(s0, j, n), n, dt, &after, &before, &step);
    out[j] = n < 2 ? 0.0 : (x[after * stride] - x[before * stride]) / step;
  }
}

/* atan(x) for |x| <= SERIES_LIMIT: its Taylor series to x^17, Horner's scheme; the first term
 * left out, x^19 / 19, is below 2.9e-18 |x| there (under a fortieth of an ulp of the result) */
#define SERIES_LIMIT 0.125
INLINE int in_series(double cos_d, double x) { return cos_d > 0.0 && fabs(x) <= SERIES_LIMIT; }
INLINE double small_atan(double x) {
  double x2 = x * x;
  double p = 1.0 / 17.0;
  p = -1.0 / 15.0 + x2 * p;
  p = 1.0 / 13.0 + x2 * p;
  p = -1.0 / 11.0 + x2 * p;
  p = 1.0 / 9.0 + x2 * p;
  p = -1.0 / 7.0 + x2 * p;
  p = 1.0 / 5.0 + x2 * p;
  p = -1.0 / 3.0 + x2 * p;
  p = 1.0 + x2 * p;
  return x * p;
}

/* joint rates [rad/s] at the block's samples of a joint whose cosines and sines are c[0], c[1],
 * ... and s[...] (n samples spaced dt): the differences of rates(), of the angles, taken as the
 * angle between the neighbouring samples' directions, atan2(sin d, cos d) with
 * sin d = s_a c_b - c_a s_b, cos d = c_a c_b + s_a s_b: the series small_atan(sin d / cos d) for
 * the small angles between samples, atan2 itself (one lane at a time) for any other. No angle
 * is needed (and none wraps at +-pi). */
INLINE void angle_rates(const double* c, const double* s, int n, int s0, double dt, lane out) {
  lane sin_d, cos_d, step;
  int large = 0;
  if (s0 >= 1 && s0 + BLOCK < n) {   /* inside the samples: the same, on contiguous neighbours */
    const double *ca = c + s0 + 1, *sa = s + s0 + 1, *cb = c + s0 - 1, *sb = s + s0 - 1;
    for (int j = 0; j < BLOCK; j++) {
      step[j] = 2 * dt;
      sin_d[j] = sa[j] * cb[j] - ca[j] * sb[j];
      cos_d[j] = ca[j] * cb[j] + sa[j] * sb[j];
    }
  } else {
    for (int j = 0; j < BLOCK; j++) {
      int after, before;
      neighbours(sample_of(s0, j, n), n, dt, &after, &before, &step[j]);
      sin_d[j] = s[after] * c[before] - c[after] * s[before];
      cos_d[j] = c[after] * c[before] + s[after] * s[before];
    }
  }
  for (int j = 0; j < BLOCK; j++) {
    double x = sin_d[j] / cos_d[j];
    int small = in_series(cos_d[j], x);
    large |= !small;
    out[j] = n < 2 ? 0.0 : (small ? small_atan(x) : 0.0) / step[j];
  }
  if (large && n >= 2)
    for (int j = 0; j < BLOCK; j++)
      if (!in_series(cos_d[j], sin_d[j] / cos_d[j])) out[j] = atan2(sin_d[j], cos_d[j]) / step[j];
}

/* Whole-body COM (3 lanes) [m] of a block: pelvis p0 (3 lanes) [m]; the joints' cosines and
 * sines c[k][leg], s[k][leg] (lanes). */
INLINE void block_com(const int* axes, const double* constants, const lane p0[3],
                      const lane c[NJOINT][NLEG], const lane s[NJOINT][NLEG], lane com[3]) {
  const double mass = constants[C_MASS], rigid_mass = constants[C_RIGID_MASS];
  lane first[3];
  for (int a = 0; a < 3; a++)
    for (int j = 0; j < BLOCK; j++)
      first[a][j] = rigid_mass * (p0[a][j] + constants[C_RIGID_COM + a]);
  for (int leg = 0; leg < NLEG; leg++) {
    lane R[9], p[3], offset[3], lever[3];
    identity(R);
    for (int a = 0; a < 3; a++)
      for (int j = 0; j < BLOCK; j++) p[a][j] = p0[a][j];
    for (int k = 0; k < NJOINT; k++) {
      const double* b = body(constants, leg, k);
      apply((const lane*)R, b + B_PLACEMENT, offset);
      for (int a = 0; a < 3; a++)
        for (int j = 0; j < BLOCK; j++) p[a][j] += offset[a][j];
      rotate(R, axes[k], c[k][leg], s[k][leg]);
      apply((const lane*)R, b + B_LEVER, lever);
      for (int a = 0; a < 3; a++)
        for (int j = 0; j < BLOCK; j++) first[a][j] += b[B_MASS] * (p[a][j] + lever[a][j]);
    }
  }
  for (int a = 0; a < 3; a++)
    for (int j = 0; j < BLOCK; j++) com[a][j] = first[a][j] / mass;
}

/* sqrt(1 - x^2) for x in [-1, 1], as (1 - x)(1 + x): exact factors near |x| = 1 */
INLINE double cofactor(double x) { return sqrt((1.0 - x) * (1.0 + x)); }

/* sqrt(x^2 + y^2): hypot without its overflow guard (lengths in metres, products of sines) */
INLINE double norm2(double x, double y) { return sqrt(x * x + y * y); }

/* cos, sin of atan2(y, x): (x, y) / |(x, y)|, and (1, 0) for atan2(0, 0) = 0 */
INLINE void direction(double y, double x, double* c, double* s) {
  double h = norm2(x, y);
  double cx = x / h, sy = y / h;   /* both computed, one kept: the lanes stay branch-free */
  *c = h == 0.0 ? 1.0 : cx;
  *s = h == 0.0 ? 0.0 : sy;
}

/* np.clip(x, -1, 1) (NaN passes through) */
INLINE double clip1(double x) { return x > 1.0 ? 1.0 : (x < -1.0 ? -1.0 : x); }

/* Leg IK of gaitregen/ik.py's legs_ik_upright_flat (upright pelvis, flat feet) for one leg and
 * one sample, r = hip centre - ankle [m], without the angles: their cosines c[k] and sines s[k]
 * (joint order hip pitch, hip roll, hip yaw, knee, ankle roll, ankle pitch), from the formulas'
 * intermediate quantities (the clips as in ik.py, so unreachable samples agree too). ik:
 * thigh length a, shank length b [m]. */
INLINE void leg_ik(const double* ik, double rx, double ry, double rz, double c[NJOINT],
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

/* The block's pelvis (3 lanes) and the cosines and sines of both legs' IK (lanes). */
INLINE void block_ik(int n, int s0, const double* ik, const double* pelvis, const double* left,
                     const double* right, lane p0[3], lane c[NJOINT][NLEG],
                     lane s[NJOINT][NLEG]) {
  for (int a = 0; a < 3; a++)
    for (int j = 0; j < BLOCK; j++) p0[a][j] = pelvis[3 * sample_of(s0, j, n) + a];
  for (int leg = 0; leg < NLEG; leg++) {
    const double* ankle = leg == 0 ? left : right;
    double offset = leg == 0 ? ik[IK_HIP_OFFSET] : -ik[IK_HIP_OFFSET];
    lane r[3];
    for (int a = 0; a < 3; a++)
      for (int j = 0; j < BLOCK; j++) r[a][j] = ankle[3 * sample_of(s0, j, n) + a];
    for (int j = 0; j < BLOCK; j++) {
      r[0][j] = p0[0][j] - r[0][j];
      r[1][j] = p0[1][j] + offset - r[1][j];
      r[2][j] = p0[2][j] - r[2][j];
    }
    for (int j = 0; j < BLOCK; j++) {
      double cl[NJOINT], sl[NJOINT];
      leg_ik(ik, r[0][j], r[1][j], r[2][j], cl, sl);
      for (int k = 0; k < NJOINT; k++) c[k][leg][j] = cl[k], s[k][leg][j] = sl[k];
    }
  }
}

/* the block's lanes of a (6, 2, n) array, and back (the lanes past the end are not stored) */
INLINE void load_joints(const double* x, int n, int s0, lane out[NJOINT][NLEG]) {
  for (int k = 0; k < NJOINT; k++)
    for (int leg = 0; leg < NLEG; leg++)
      for (int j = 0; j < BLOCK; j++)
        out[k][leg][j] = x[(k * NLEG + leg) * n + sample_of(s0, j, n)];
}

INLINE void store_joints(const lane in[NJOINT][NLEG], int n, int s0, double* x) {
  int count = n - s0 < BLOCK ? n - s0 : BLOCK;
  for (int k = 0; k < NJOINT; k++)
    for (int leg = 0; leg < NLEG; leg++)
      for (int j = 0; j < count; j++) x[(k * NLEG + leg) * n + s0 + j] = in[k][leg][j];
}

/* rows (count of them) of an (n, width) array from lanes */
INLINE void store_rows(const lane* in, int width, int count, double* x) {
  for (int a = 0; a < width; a++)
    for (int j = 0; j < count; j++) x[width * j + a] = in[a][j];
}

/* Whole-body COM (n, 3) [m] for n samples. */
EXPORT void gr_mb_com(int n, const int* axes, const double* constants, const double* pelvis,
                      const double* cosines, const double* sines, double* com) {
  for (int s0 = 0; s0 < n; s0 += BLOCK) {
    lane p0[3], c[NJOINT][NLEG], s[NJOINT][NLEG], out[3];
    for (int a = 0; a < 3; a++)
      for (int j = 0; j < BLOCK; j++) p0[a][j] = pelvis[3 * sample_of(s0, j, n) + a];
    load_joints(cosines, n, s0, c);
    load_joints(sines, n, s0, s);
    block_com(axes, constants, (const lane*)p0, (const lane(*)[NLEG])c,
              (const lane(*)[NLEG])s, out);
    store_rows((const lane*)out, 3, n - s0 < BLOCK ? n - s0 : BLOCK, com + 3 * s0);
  }
}

/* The leg IK of n samples from pelvis, left and right ankle positions (n, 3) each [m]: cosines
 * and sines (6, 2, n) (joint, leg, sample), and, unless angles is NULL, the angles [rad] (same
 * layout) as atan2(sin, cos). */
EXPORT void gr_mb_ik(int n, const double* ik, const double* pelvis, const double* left,
                     const double* right, double* angles, double* cosines, double* sines) {
  for (int s0 = 0; s0 < n; s0 += BLOCK) {
    lane p0[3], c[NJOINT][NLEG], s[NJOINT][NLEG];
    block_ik(n, s0, ik, pelvis, left, right, p0, c, s);
    store_joints((const lane(*)[NLEG])c, n, s0, cosines);
    store_joints((const lane(*)[NLEG])s, n, s0, sines);
  }
  if (angles)
    for (int at = 0; at < NJOINT * NLEG * n; at++) angles[at] = atan2(sines[at], cosines[at]);
}

/* Whole-body COM (n, 3) [m] for n samples from pelvis, left and right ankle positions (n, 3)
 * each [m]: the leg IK (gr_mb_ik's cosines and sines) and gr_mb_com, block by block. */
EXPORT void gr_mb_com_ik(int n, const int* axes, const double* constants, const double* ik,
                         const double* pelvis, const double* left, const double* right,
                         double* com) {
  for (int s0 = 0; s0 < n; s0 += BLOCK) {
    lane p0[3], c[NJOINT][NLEG], s[NJOINT][NLEG], out[3];
    block_ik(n, s0, ik, pelvis, left, right, p0, c, s);
    block_com(axes, constants, (const lane*)p0, (const lane(*)[NLEG])c,
              (const lane(*)[NLEG])s, out);
    store_rows((const lane*)out, 3, n - s0 < BLOCK ? n - s0 : BLOCK, com + 3 * s0);
  }
}

/* A body's spin angular momentum in the world frame (3 lanes) [kg m^2/s], R I R^T w: its
 * rotation R (9 lanes), angular velocity w (3 lanes) [rad/s], inertia I (constant, about its
 * COM, in its frame) from its constants b. */
INLINE void spin_world(const double* b, const lane R[9], const lane w[3], lane world[3]) {
  lane local[3], spin[3];
  for (int a = 0; a < 3; a++)   /* R^T w */
    for (int j = 0; j < BLOCK; j++)
      local[a][j] = R[a][j] * w[0][j] + R[3 + a][j] * w[1][j] + R[6 + a][j] * w[2][j];
  for (int a = 0; a < 3; a++)   /* I local, I constant */
    for (int j = 0; j < BLOCK; j++)
      spin[a][j] = b[B_INERTIA + 3 * a] * local[0][j] + b[B_INERTIA + 3 * a + 1] * local[1][j]
                   + b[B_INERTIA + 3 * a + 2] * local[2][j];
  for (int a = 0; a < 3; a++)   /* R spin */
    for (int j = 0; j < BLOCK; j++)
      world[a][j] = R[3 * a][j] * spin[0][j] + R[3 * a + 1][j] * spin[1][j]
                    + R[3 * a + 2][j] * spin[2][j];
}

/* Whole-body COM (n, 3) [m] and centroidal momentum (n, 6) [P, L about the COM] for n samples
 * spaced dt [s], velocities from central differences of the pelvis positions and of the joint
 * angles (angle_rates, from the cosines and sines). */
EXPORT void gr_mb_momentum(int n, double dt, const int* axes, const double* constants,
                           const double* pelvis, const double* cosines, const double* sines,
                           double* com, double* momentum) {
  const double mass = constants[C_MASS], rigid_mass = constants[C_RIGID_MASS];
  for (int s0 = 0; s0 < n; s0 += BLOCK) {
    lane body_com[NLEG][NJOINT][3], body_velocity[NLEG][NJOINT][3], body_spin[NLEG][NJOINT][3];
    lane p0[3], v0[3], rigid_com[3], first[3], linear[3], cs[NJOINT][NLEG], sn[NJOINT][NLEG];
    for (int a = 0; a < 3; a++) {
      rates(pelvis + a, 3, n, s0, dt, v0[a]);
      for (int j = 0; j < BLOCK; j++) {
        p0[a][j] = pelvis[3 * sample_of(s0, j, n) + a];
        rigid_com[a][j] = p0[a][j] + constants[C_RIGID_COM + a];
        first[a][j] = rigid_mass * rigid_com[a][j];
        linear[a][j] = rigid_mass * v0[a][j];
      }
    }
    load_joints(cosines, n, s0, cs);
    load_joints(sines, n, s0, sn);
    for (int leg = 0; leg < NLEG; leg++) {
      lane R[9], p[3], v[3], w[3];
      identity(R);
      for (int a = 0; a < 3; a++)
        for (int j = 0; j < BLOCK; j++) p[a][j] = p0[a][j], v[a][j] = v0[a][j], w[a][j] = 0.0;
      for (int k = 0; k < NJOINT; k++) {
        const double* b = body(constants, leg, k);
        lane offset[3], lever[3], turn[3], qd;
        apply((const lane*)R, b + B_PLACEMENT, offset);
        for (int a = 0; a < 3; a++)
          for (int j = 0; j < BLOCK; j++) p[a][j] += offset[a][j];
        if (k > 0) {
          cross((const lane*)w, (const lane*)offset, turn);
          for (int a = 0; a < 3; a++)
            for (int j = 0; j < BLOCK; j++) v[a][j] += turn[a][j];
        }
        rotate(R, axes[k], cs[k][leg], sn[k][leg]);
        apply((const lane*)R, b + B_LEVER, lever);
        angle_rates(cosines + (k * NLEG + leg) * n, sines + (k * NLEG + leg) * n, n, s0, dt, qd);
        for (int a = 0; a < 3; a++)
          for (int j = 0; j < BLOCK; j++) w[a][j] += R[3 * a + axes[k]][j] * qd[j];
        cross((const lane*)w, (const lane*)lever, turn);
        for (int a = 0; a < 3; a++)
          for (int j = 0; j < BLOCK; j++) {
            body_com[leg][k][a][j] = p[a][j] + lever[a][j];
            body_velocity[leg][k][a][j] = v[a][j] + turn[a][j];
            first[a][j] += b[B_MASS] * body_com[leg][k][a][j];
            linear[a][j] += b[B_MASS] * body_velocity[leg][k][a][j];
          }
        spin_world(b, (const lane*)R, (const lane*)w, body_spin[leg][k]);
      }
    }
    lane c[3], relative[3], angular[3];
    for (int a = 0; a < 3; a++)
      for (int j = 0; j < BLOCK; j++) {
        c[a][j] = first[a][j] / mass;
        relative[a][j] = rigid_com[a][j] - c[a][j];
      }
    cross((const lane*)relative, (const lane*)v0, angular);
    for (int a = 0; a < 3; a++)
      for (int j = 0; j < BLOCK; j++) angular[a][j] *= rigid_mass;
    for (int leg = 0; leg < NLEG; leg++) {
      for (int k = 0; k < NJOINT; k++) {
        const double* b = body(constants, leg, k);
        const lane* world = (const lane*)body_spin[leg][k];
        lane orbit[3];
        for (int a = 0; a < 3; a++)
          for (int j = 0; j < BLOCK; j++) relative[a][j] = body_com[leg][k][a][j] - c[a][j];
        cross((const lane*)relative, (const lane*)body_velocity[leg][k], orbit);
        for (int a = 0; a < 3; a++)
          for (int j = 0; j < BLOCK; j++) angular[a][j] += b[B_MASS] * orbit[a][j] + world[a][j];
      }
    }
    int count = n - s0 < BLOCK ? n - s0 : BLOCK;
    store_rows((const lane*)c, 3, count, com + 3 * s0);
    for (int a = 0; a < 3; a++)
      for (int j = 0; j < count; j++) {
        momentum[6 * (s0 + j) + a] = linear[a][j];
        momentum[6 * (s0 + j) + 3 + a] = angular[a][j];
      }
  }
}

/* gr_mb_momentum from pelvis, left and right ankle positions (n, 3) each [m]: gr_mb_ik (no
 * angles) into the caller's scratch arrays cosines, sines (12 n doubles each), then
 * gr_mb_momentum. */
EXPORT void gr_mb_momentum_ik(int n, double dt, const int* axes, const double* constants,
                              const double* ik, const double* pelvis, const double* left,
                              const double* right, double* cosines, double* sines, double* com,
                              double* momentum) {
  gr_mb_ik(n, ik, pelvis, left, right, 0, cosines, sines);
  gr_mb_momentum(n, dt, axes, constants, pelvis, cosines, sines, com, momentum);
}

/* The multi-body ZMP (n, 2) [m] on the ground from COM (n, 3) [m] and [P, L] (n, 6) of samples
 * spaced dt [s] (multibody.py's _zmp, the same floats: rates as numpy.gradient's, central
 * differences, one-sided at the ends, zero for one sample); weight = m g [N]. */
EXPORT void gr_mb_zmp(int n, double dt, double weight, const double* com, const double* momentum,
                      double* zmp) {
  for (int s = 0; s < n; s++) {
    double rate[6], step;
    int after, before;
    neighbours(s, n, dt, &after, &before, &step);
    for (int a = 0; a < 6; a++)
      rate[a] = n < 2 ? 0.0 : (momentum[6 * after + a] - momentum[6 * before + a]) / step;
    double denominator = weight + rate[2];
    const double* c = com + 3 * s;
    zmp[2 * s] = c[0] - (c[2] * rate[0] + rate[4]) / denominator;
    zmp[2 * s + 1] = c[1] - (c[2] * rate[1] - rate[3]) / denominator;
  }
}

/* Stage 2's chord iteration (gaitregen/pattern.py _match_multibody_com's loop, the same floats):
 * at most max_iterations times, error = target (n, 2) - com[:, :2]; stop when the largest
 * |error| is below tolerance [m]; else pelvis[:, :2] += error / sensitivity (2) and com =
 * gr_mb_com_ik(pelvis). pelvis (n, 3) [m] and com (n, 3) [m] (of that pelvis on entry) are
 * updated in place. Returns 1 when it stopped on the tolerance, 0 when the iterations ran out. */
EXPORT int gr_mb_match_com(int n, const int* axes, const double* constants, const double* ik,
                           const double* target, const double* sensitivity, double tolerance,
                           int max_iterations, double* pelvis, const double* left,
                           const double* right, double* com) {
  for (int iteration = 0; iteration < max_iterations; iteration++) {
    double worst = 0.0;
    int unordered = 0;   /* a NaN error: np.max is NaN, never below the tolerance */
    for (int s = 0; s < n; s++)
      for (int a = 0; a < 2; a++) {
        double e = fabs(target[2 * s + a] - com[3 * s + a]);
        unordered |= e != e;
        worst = e > worst ? e : worst;
      }
    if (!unordered && worst < tolerance) return 1;
    for (int s = 0; s < n; s++)
      for (int a = 0; a < 2; a++)
        pelvis[3 * s + a] += (target[2 * s + a] - com[3 * s + a]) / sensitivity[a];
    gr_mb_com_ik(n, axes, constants, ik, pelvis, left, right, com);
  }
  return 0;
}
