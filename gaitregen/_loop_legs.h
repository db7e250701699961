/* The estimator's kinematics and the leg IK of gaitregen/_loop.c, kept apart so that neither
 * file passes 800 lines: a fragment of _loop.c, included once after its Loop struct and
 * helpers (it uses them), not a header of its own. Each function names the Python one it
 * mirrors (estimator.py, ik.py). Part of the loop kernel's source: its text is in the
 * library's cache key (cbuild.KERNELS, compiled.py). */
#ifndef GR_LOOP_LEGS_H
#define GR_LOOP_LEGS_H

/* ---- estimator kinematics (estimator.py Estimator._kinematics) --------------------------- */
static void mat_mul(const double* a, const double* b, double* c) {   /* c = a b, 3x3 row-major */
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      c[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

static void mat_vec(const double* a, const double* v, double* out) {
  for (int i = 0; i < 3; ++i) out[i] = a[3 * i] * v[0] + a[3 * i + 1] * v[1] + a[3 * i + 2] * v[2];
}

static void joint_rotation(int type, const double* axis, double angle, double* R) {
  double c = cos(angle), s = sin(angle);
  switch (type) {
    case JOINT_RX: {
      double r[9] = {1, 0, 0, 0, c, -s, 0, s, c};
      memcpy(R, r, sizeof r);
      break;
    }
    case JOINT_RY: {
      double r[9] = {c, 0, s, 0, 1, 0, -s, 0, c};
      memcpy(R, r, sizeof r);
      break;
    }
    case JOINT_RZ: {
      double r[9] = {c, -s, 0, s, c, 0, 0, 0, 1};
      memcpy(R, r, sizeof r);
      break;
    }
    default: {   /* Rodrigues: c I + (1 - c) a a^T + s [a]x */
      double x = axis[0], y = axis[1], z = axis[2], k = 1.0 - c;
      double r[9] = {c + k * x * x, k * x * y - s * z, k * x * z + s * y,
                     k * x * y + s * z, c + k * y * y, k * y * z - s * x,
                     k * x * z - s * y, k * y * z + s * x, c + k * z * z};
      memcpy(R, r, sizeof r);
    }
  }
}

/* COM and both ankles relative to the pelvis origin, world axes [m].
 * Mirrors estimator.py Estimator._kinematics (Pinocchio's kinematics there) */
static void kinematics(Loop* L, const double* quat_wxyz, const double* encoders, double* com) {
  double w1 = quat_wxyz[0], x1 = quat_wxyz[1], y1 = quat_wxyz[2], z1 = quat_wxyz[3];
  double w2 = L->imu_to_pelvis_q[0], x2 = L->imu_to_pelvis_q[1], y2 = L->imu_to_pelvis_q[2],
         z2 = L->imu_to_pelvis_q[3];
  /* Hamilton product (estimator.py), then the unit quaternion's rotation matrix */
  double x = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2;
  double y = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2;
  double z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2;
  double w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2;
  double tx = 2 * x, ty = 2 * y, tz = 2 * z;
  double twx = tx * w, twy = ty * w, twz = tz * w, txx = tx * x, txy = ty * x, txz = tz * x;
  double tyy = ty * y, tyz = tz * y, tzz = tz * z;
  double oR[MAX_JOINTS][9], op[MAX_JOINTS][3], acc[MAX_JOINTS][3], macc[MAX_JOINTS];
  double root[9] = {1 - (tyy + tzz), txy - twz, txz + twy,
                    txy + twz, 1 - (txx + tzz), tyz - twx,
                    txz - twy, tyz + twx, 1 - (txx + tyy)};
  memcpy(oR[1], root, sizeof root);
  op[1][0] = op[1][1] = op[1][2] = 0.0;
  for (int j = 2; j < L->nj; ++j) {
    double Rj[9], Rl[9], v[3];
    joint_rotation(L->type[j], L->axis[j], encoders[L->enc[j]], Rj);
    mat_mul(L->place_R[j], Rj, Rl);
    int p = L->parent[j];
    mat_mul(oR[p], Rl, oR[j]);
    mat_vec(oR[p], L->place_p[j], v);
    op[j][0] = op[p][0] + v[0];
    op[j][1] = op[p][1] + v[1];
    op[j][2] = op[p][2] + v[2];
  }
  for (int j = 1; j < L->nj; ++j) {
    double v[3];
    mat_vec(oR[j], L->lever[j], v);
    for (int i = 0; i < 3; ++i) acc[j][i] = L->mass[j] * (v[i] + op[j][i]);
    macc[j] = L->mass[j];
  }
  for (int j = L->nj - 1; j > 1; --j) {   /* subtree sums, leaves first */
    int p = L->parent[j];
    for (int i = 0; i < 3; ++i) acc[p][i] += acc[j][i];
    macc[p] += macc[j];
  }
  for (int i = 0; i < 3; ++i) com[i] = acc[1][i] / macc[1];
  for (int s = 0; s < 2; ++s) {
    memcpy(L->ankles_from_pelvis[s], op[L->ankle_joint[s]], 3 * sizeof(double));
    memcpy(L->ankle_R[s], oR[L->ankle_joint[s]], 9 * sizeof(double));
    L->ankle_z[s][0] = oR[L->ankle_joint[s]][2];   /* column 2, rows 0 and 1 */
    L->ankle_z[s][1] = oR[L->ankle_joint[s]][5];
  }
}

/* ---- the tilt correction (estimator.py, module docstring) ----------------------------------- */
/* Mirrors estimator.py Estimator._tilted */
static void tilted(const Loop* L, const double* quat, double* q) {
  double w2 = quat[0], x2 = quat[1], y2 = quat[2], z2 = quat[3];
  double ox = L->tilt_offset[0], oy = L->tilt_offset[1];
  double angle = hypot(ox, oy);   /* libm's, as leg_ik's mirror of math.hypot: the two loops
                                     agree to rounding (compiled.py), not bit for bit */
  if (angle == 0.0) {
    memcpy(q, quat, 4 * sizeof(double));
    return;
  }
  double half = 0.5 * angle;
  double scale = sin(half) / angle;
  double w1 = cos(half), x1 = ox * scale, y1 = oy * scale;   /* z1 = 0 */
  q[0] = w1 * w2 - x1 * x2 - y1 * y2;
  q[1] = w1 * x2 + x1 * w2 + y1 * z2;
  q[2] = w1 * y2 - x1 * z2 + y1 * w2;
  q[3] = w1 * z2 + x1 * y2 - y1 * x2;
  double norm = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  for (int i = 0; i < 4; ++i) q[i] = q[i] / norm;
}

/* Mirrors estimator.py Estimator._pull_tilt (the feet's z axes of this tick's kinematics) */
static void pull_tilt(Loop* L) {
  double error_x = -0.5 * (L->ankle_z[0][1] + L->ankle_z[1][1]);   /* [rad] roll error */
  double error_y = 0.5 * (L->ankle_z[0][0] + L->ankle_z[1][0]);    /* [rad] pitch error */
  if (!(isfinite(error_x) && isfinite(error_y))) return;
  double k = L->tilt_gain;
  L->tilt_offset[0] = L->tilt_offset[0] - k * error_x;
  L->tilt_offset[1] = L->tilt_offset[1] - k * error_y;
}

/* Mirrors estimator.py KalmanEstimator.filter: p the kinematic COM, com and the ankles this
 * tick's kinematics (relative to the pelvis), zmp the measured ZMP or NULL. The same loops in
 * the same order as there (5 states, 2 measurements), so the same floats. */
enum { KF_N = 5 };   /* the filter's states per axis (estimator.py _N) */

/* The filter's sum of KF_N products x[k sx] y[k sy], from k = 0 (estimator.py _dot's order) */
static double kf_dot(const double* x, int sx, const double* y, int sy) {
  double acc = 0.0;
  for (int k = 0; k < KF_N; ++k) acc += x[k * sx] * y[k * sy];
  return acc;
}

static void kalman(Loop* L, const double* p, const double* com, const double* zmp, double* pos,
                   double* vel) {
  enum { N = KF_N, M = 2 };
  const double* al = L->ankles_from_pelvis[0];
  const double* ar = L->ankles_from_pelvis[1];
  double relative[2][3];
  for (int i = 0; i < 3; ++i) {
    relative[0][i] = com[i] - al[i];
    relative[1][i] = com[i] - ar[i];
  }
  double wl = L->weights[0], wr = L->weights[1];
  double* odometry = L->kf_odometry;
  if (!L->kf_started) {
    L->kf_started = 1;
    for (int i = 0; i < 3; ++i) odometry[i] = p[i];
    L->kf_input[0] = p[0];
    L->kf_input[1] = p[1];
    for (int a = 0; a < 2; ++a) {
      L->kf_state[a][0] = p[a];
      for (int i = 1; i < N; ++i) L->kf_state[a][i] = 0.0;
    }
    memcpy(L->kf_relative, relative, sizeof relative);
    memcpy(L->kf_rotations, L->ankle_R, sizeof L->kf_rotations);
    for (int i = 0; i < 3; ++i) {
      pos[i] = p[i];
      vel[i] = 0.0;
    }
    return;
  }
  /* KalmanEstimator._increment: each foot's step, its roll about its centre of pressure */
  double steps[2][3];
  for (int side = 0; side < 2; ++side) {
    for (int j = 0; j < 3; ++j) steps[side][j] = relative[side][j] - L->kf_relative[side][j];
    if (!L->cop_valid[side]) continue;
    double cx = L->cop[side][0], cy = L->cop[side][1];   /* inside its edges: flat, no roll */
    if (L->kf_flat[1] < cx && cx < L->kf_flat[0] && -L->kf_flat[2] < cy && cy < L->kf_flat[2])
      continue;
    double k0 = -L->cop[side][0], k1 = -L->cop[side][1], k2 = L->kf_ankle_height;
    const double* now = L->ankle_R[side];
    const double* before = L->kf_rotations[side];
    for (int j = 0; j < 3; ++j)
      steps[side][j] = steps[side][j] + ((now[3 * j] - before[3 * j]) * k0 +
                                         (now[3 * j + 1] - before[3 * j + 1]) * k1 +
                                         (now[3 * j + 2] - before[3 * j + 2]) * k2);
  }
  odometry[0] += wl * steps[0][0] + wr * steps[1][0];
  odometry[1] += wl * steps[0][1] + wr * steps[1][1];
  double dz = wl * steps[0][2] + wr * steps[1][2];
  odometry[2] += dz;
  memcpy(L->kf_relative, relative, sizeof relative);
  memcpy(L->kf_rotations, L->ankle_R, sizeof L->kf_rotations);
  L->kf_z_velocity += L->kf_z_gain * (dz / L->dt - L->kf_z_velocity);
  if (zmp) {
    L->kf_input[0] = zmp[0];
    L->kf_input[1] = zmp[1];
  }
  double (*A)[5] = L->kf_a, (*H)[5] = L->kf_h, (*P)[5] = L->kf_p;
  for (int a = 0; a < 2; ++a) {   /* predict: x = A x + B u */
    double x[N];
    memcpy(x, L->kf_state[a], sizeof x);
    for (int i = 0; i < N; ++i) L->kf_state[a][i] = kf_dot(A[i], 1, x, 1) + L->kf_b[i] * L->kf_input[a];
  }
  double ap[N][N];   /* P = A P A^T + Q */
  for (int i = 0; i < N; ++i)
    for (int j = 0; j < N; ++j) ap[i][j] = kf_dot(A[i], 1, &P[0][j], N);
  for (int i = 0; i < N; ++i)
    for (int j = 0; j < N; ++j) P[i][j] = kf_dot(ap[i], 1, A[j], 1) + L->kf_q[i][j];
  double pht[N][M], sm[M][M];   /* K = P H^T S^-1, S = H P H^T + R */
  for (int i = 0; i < N; ++i)
    for (int c = 0; c < M; ++c) pht[i][c] = kf_dot(P[i], 1, H[c], 1);
  for (int row = 0; row < M; ++row)
    for (int c = 0; c < M; ++c)
      sm[row][c] = kf_dot(H[row], 1, &pht[0][c], M) + (row == c ? L->kf_r[row] : 0.0);
  double det = sm[0][0] * sm[1][1] - sm[0][1] * sm[1][0];
  double inverse[M][M] = {{sm[1][1] / det, -sm[0][1] / det}, {-sm[1][0] / det, sm[0][0] / det}};
  double gain[N][M];
  for (int i = 0; i < N; ++i)
    for (int c = 0; c < M; ++c) gain[i][c] = pht[i][0] * inverse[0][c] + pht[i][1] * inverse[1][c];
  for (int a = 0; a < 2; ++a) {   /* x += K (y - H x) */
    double* x = L->kf_state[a];
    double y[M] = {p[a], odometry[a]}, innovation[M];
    for (int row = 0; row < M; ++row) innovation[row] = y[row] - kf_dot(H[row], 1, x, 1);
    for (int i = 0; i < N; ++i)
      x[i] = x[i] + (gain[i][0] * innovation[0] + gain[i][1] * innovation[1]);
  }
  for (int i = 0; i < N; ++i)   /* P -= K H P, kept symmetric */
    for (int j = i; j < N; ++j) P[i][j] = P[i][j] - (gain[i][0] * pht[j][0] + gain[i][1] * pht[j][1]);
  for (int i = 0; i < N; ++i)
    for (int j = 0; j < i; ++j) P[i][j] = P[j][i];
  pos[0] = p[0];   /* the reference-anchored kinematic COM (KalmanEstimator's docstring) */
  pos[1] = p[1];
  pos[2] = p[2];
  vel[0] = L->kf_state[0][1];
  vel[1] = L->kf_state[1][1];
  vel[2] = L->kf_z_velocity;
}

/* Mirrors estimator.py Estimator.update_floats (measure, then ComEstimator.filter or
 * KalmanEstimator.filter) */
static void estimate(Loop* L, const double* quat, const double* encoders, double f_left,
                     double f_right, const double* rl, const double* rr, const double* zmp,
                     double* pos, double* vel,
                     double* quat_used) {   /* quat_used: estimator.py imu_quat_used */
  double com[3];
  if (L->tilt_gain != 0.0) tilted(L, quat, quat_used);
  else memcpy(quat_used, quat, 4 * sizeof(double));
  kinematics(L, quat_used, encoders, com);
  if (L->tilt_gain != 0.0 && f_left > L->tilt_support_force && f_right > L->tilt_support_force)
    pull_tilt(L);
  f_left = 0.0 > f_left ? 0.0 : f_left;
  f_right = 0.0 > f_right ? 0.0 : f_right;
  int left_loaded = f_left > L->min_support_force, right_loaded = f_right > L->min_support_force;
  if (left_loaded && right_loaded) {
    double total = f_left + f_right;
    L->weights[0] = f_left / total;
    L->weights[1] = f_right / total;
  } else if (left_loaded) {
    L->weights[0] = f_left / f_left;
    L->weights[1] = 0.0;
  } else if (right_loaded) {
    L->weights[0] = 0.0;
    L->weights[1] = f_right / f_right;
  }
  const double* al = L->ankles_from_pelvis[0];
  const double* ar = L->ankles_from_pelvis[1];
  double p[3] = {0.0, 0.0, 0.0};
  double wl = L->weights[0], wr = L->weights[1];
  if (wl > 0.0)
    for (int i = 0; i < 3; ++i) p[i] += wl * (rl[i] + com[i] - al[i]);
  if (wr > 0.0)
    for (int i = 0; i < 3; ++i) p[i] += wr * (rr[i] + com[i] - ar[i]);
  if (L->estimator_kind == 1) {
    kalman(L, p, com, zmp, pos, vel);
    return;
  }
  /* ComEstimator.filter */
  double previous[3];
  if (L->has_previous) memcpy(previous, L->previous, sizeof previous);
  else memcpy(previous, p, sizeof previous);
  memcpy(L->previous, p, sizeof p);
  L->has_previous = 1;
  double* slot = L->window[L->window_index];
  for (int i = 0; i < 3; ++i) {
    double derivative = (p[i] - previous[i]) / L->dt;
    L->window_sum[i] += derivative - slot[i];
    slot[i] = derivative;
  }
  L->window_index = (L->window_index + 1) % L->window_len;
  L->window_fill = L->window_fill + 1 < L->window_len ? L->window_fill + 1 : L->window_len;
  for (int i = 0; i < 3; ++i) {
    pos[i] = p[i];
    vel[i] = L->window_sum[i] / L->window_fill;
  }
}

/* ---- leg IK (ik.py) ------------------------------------------------------------------------- */
/* Mirrors ik.py _knee_and_ankle: returns cos_knee; knee, pitch, cos/sin(pitch), roll through the pointers */
static double knee_and_ankle(const Loop* L, double rx, double ry, double rz, double* knee,
                             double* pitch, double* cp, double* sp, double* roll) {
  double cos_knee = (rx * rx + ry * ry + rz * rz - L->a_sq - L->b_sq) / L->two_ab;
  *knee = acos(clip1(cos_knee));
  double c = L->minus_a * sin(*knee) / hypot(rx, rz);
  double a = atan2(rz, rx) - acos(clip1(c));
  a = pymod(a + M_PI, TWO_PI) - M_PI;
  *pitch = a;
  *cp = cos(a);
  *sp = sin(a);
  *roll = atan2(ry, -*sp * rx + *cp * rz);
  return cos_knee;
}

/* Mirrors ik.py _upright_flat_leg */
static int upright_flat_leg(const Loop* L, double offset, const double* pelvis,
                            const double* ankle, double* angles) {
  double rx = pelvis[0] - ankle[0], ry = pelvis[1] + offset - ankle[1], rz = pelvis[2] - ankle[2];
  double knee, pitch, cp, sp, roll;
  double cos_knee = knee_and_ankle(L, rx, ry, rz, &knee, &pitch, &cp, &sp, &roll);
  double cr = cos(roll), sr = sin(roll), ck = cos(knee), sk = sin(knee);
  double t12 = -(sr * ck);
  angles[0] = atan2(-sp * cr * ck - cp * sk, cp * cr * ck - sp * sk);
  angles[1] = asin(clip1(t12));
  angles[2] = atan2(sr * sk, cr);
  angles[3] = knee;
  angles[4] = roll;
  angles[5] = pitch;
  return cos_knee <= 1.0;
}

/* Mirrors ik.py _one_pose_leg with flat feet (foot rotation the identity, its products kept as ik.py has them) */
static int one_pose_leg(const Loop* L, double offset, const double* pelvis, const double* P,
                        const double* ankle, double* angles) {
  static const double F[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  double p00 = P[0], p01 = P[1], p02 = P[2], p10 = P[3], p11 = P[4], p12 = P[5];
  double p20 = P[6], p21 = P[7], p22 = P[8];
  double d0 = pelvis[0] + offset * p01 - ankle[0];
  double d1 = pelvis[1] + offset * p11 - ankle[1];
  double d2 = pelvis[2] + offset * p21 - ankle[2];
  double f00 = F[0], f01 = F[1], f02 = F[2], f10 = F[3], f11 = F[4], f12 = F[5];
  double f20 = F[6], f21 = F[7], f22 = F[8];
  double rx = f00 * d0 + f10 * d1 + f20 * d2;
  double ry = f01 * d0 + f11 * d1 + f21 * d2;
  double rz = f02 * d0 + f12 * d1 + f22 * d2;
  double knee, pitch, cp, sp, roll;
  double cos_knee = knee_and_ankle(L, rx, ry, rz, &knee, &pitch, &cp, &sp, &roll);
  double m00 = p00 * f00 + p10 * f10 + p20 * f20;
  double m01 = p00 * f01 + p10 * f11 + p20 * f21;
  double m02 = p00 * f02 + p10 * f12 + p20 * f22;
  double m10 = p01 * f00 + p11 * f10 + p21 * f20;
  double m11 = p01 * f01 + p11 * f11 + p21 * f21;
  double m12 = p01 * f02 + p11 * f12 + p21 * f22;
  double m20 = p02 * f00 + p12 * f10 + p22 * f20;
  double m21 = p02 * f01 + p12 * f11 + p22 * f21;
  double m22 = p02 * f02 + p12 * f12 + p22 * f22;
  double a00 = m00 * cp + m02 * sp, a02 = m02 * cp - m00 * sp;
  double a10 = m10 * cp + m12 * sp, a12 = m12 * cp - m10 * sp;
  double a20 = m20 * cp + m22 * sp, a22 = m22 * cp - m20 * sp;
  double cr = cos(roll), sr = sin(roll);
  double b02 = m01 * sr + a02 * cr;
  double b11 = m11 * cr - a12 * sr, b12 = m11 * sr + a12 * cr;
  double b22 = m21 * sr + a22 * cr;
  double ck = cos(knee), sk = sin(knee);
  double t02 = b02 * ck - a00 * sk;
  double t10 = a10 * ck + b12 * sk;
  double t12 = -(b12 * ck - a10 * sk);
  angles[0] = atan2(t02, b22 * ck - a20 * sk);
  angles[1] = asin(clip1(t12));
  angles[2] = atan2(t10, b11);
  angles[3] = knee;
  angles[4] = roll;
  angles[5] = pitch;
  return cos_knee <= 1.0;
}

#endif /* GR_LOOP_LEGS_H */
