/* The 1 kHz closed loop of gaitregen/simulation.py (ClosedLoop.tick) and the per-tick checks of
 * gaitregen/simulation.py (SensorGuard) and gaitregen/experiment.py (the COM-error maxima, the events the Python loop must see),
 * compiled. Loaded and driven by gaitregen/compiled.py (which documents the events); the arrays
 * it shares with it (configuration, pattern row, out[], stats) are laid out in
 * gaitregen/loop_layout.py, whose offsets _loop_layout.h holds (generated; GR_* macros).
 * tests/test_compiled.py checks this file against the Python loop. Every formula here is the one
 * of the Python function named in its comment ("Mirrors ..."), in the same order of operations;
 * the COM estimator's forward kinematics (Pinocchio's in estimator.py) is written out for the
 * model's tree: revolute joints under a free-flyer root.
 *
 * Units: SI throughout (m, s, rad, N). Not thread-safe: one loop per MjData.
 */
#include <math.h>
#include <setjmp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <mujoco/mujoco.h>

#include "_loop_layout.h"

#define NSAMPLED GR_ROW_COUNT    /* pattern row (loop_layout.py ROW) */
#define MAX_JOINTS GR_MAX_JOINTS
#define MAX_WINDOW GR_MAX_WINDOW /* samples of the estimator's velocity window (paper: 30) */

enum { JOINT_RX = 0, JOINT_RY = 1, JOINT_RZ = 2, JOINT_UNALIGNED = 3 };

/* events: why gr_advance returned (bits) */
enum {
  EVENT_COUNT = 1,        /* ran the ticks asked for */
  EVENT_PUSH = 2,         /* the next tick starts at or after next_push: not run */
  EVENT_HELD = 4,         /* the last tick held non-finite sensor readings */
  EVENT_WARNING = 8,      /* a MuJoCo warning counter moved in the last tick */
  EVENT_ESTIMATE = 16,    /* the last tick's estimate was non-finite, or finite again */
  EVENT_CONTACT = 32,     /* a foot's force crossed the step detector's threshold */
  EVENT_FATAL = 64,       /* MuJoCo raised a fatal error (gr_error has its message) */
  EVENT_REFERENCE = 128,  /* a reference tick the Python loop must see (gr_set_wake) */
  EVENT_CAPTURE = 256,    /* the capture is full, or its last row closes the trace's chunk */
};

typedef struct {
  const double* columns;         /* (count, NSAMPLED) row-major */
  const signed char* support;    /* (count,) */
  double start_time, samples_per_second;
  int last_index;
  double blend_start, blend_duration;   /* this level's blend (levels >= 1 of the chain) */
} Pattern;

typedef struct {
  const mjModel* m;
  mjData* d;
  int substeps;
  /* sensors */
  int quat_adr, force_adr[2], cop_adr[2], foot_body[2], pelvis_body;
  int n_enc, enc_adr[MAX_JOINTS];
  double* sensor_last;           /* nsensordata: the last finite readings (SensorGuard) */
  int* held;                     /* nsensor: ids of the sensors held in the last tick */
  int n_held;
  /* kinematic tree, joints 1..nj-1 (1: the free-flyer root, identity placement) */
  int nj, parent[MAX_JOINTS], type[MAX_JOINTS], enc[MAX_JOINTS];
  double axis[MAX_JOINTS][3], place_R[MAX_JOINTS][9], place_p[MAX_JOINTS][3];
  double mass[MAX_JOINTS], lever[MAX_JOINTS][3];
  int ankle_joint[2];
  double imu_to_pelvis_q[4];     /* (w, x, y, z) */
  double imu_to_pelvis_R[9];     /* row-major */
  /* leg IK (ik.py) */
  double hip_offset, a_sq, b_sq, two_ab, minus_a;
  int leg_act[2][6];
  const double* nominal;         /* nu */
  int nu;
  /* estimator (estimator.py) */
  double dt, min_support_force;
  int window_len, window_index, window_fill, has_previous;
  double window[MAX_WINDOW][3], window_sum[3], previous[3], weights[2];
  double ankles_from_pelvis[2][3];
  double ankle_z[2][2];          /* x, y of each ankle frame's z axis (world axes), last update */
  double tilt_gain, tilt_support_force, tilt_offset[2];   /* the tilt correction (0: none) */
  int estimator_kind;            /* 0: kryczka2015, 1: kalman (loop_layout.py INTS) */
  /* the Kalman filter (estimator.py KalmanEstimator) */
  int kf_started;
  double kf_a[5][5], kf_b[5], kf_h[2][5], kf_q[5][5], kf_r[2], kf_p[5][5], kf_z_gain;
  double kf_state[2][5], kf_odometry[3], kf_relative[2][3], kf_input[2], kf_z_velocity;
  double kf_ankle_height, kf_flat[3], kf_rotations[2][9];
  double ankle_R[2][9];          /* the ankle frames' rotations (world axes), last kinematics */
  int cop_valid[2];              /* each foot's centre of pressure, its frame, this tick */
  double cop[2][2];
  /* feedback (feedback.py) */
  int feedback_enabled;
  double kp, kd, ki, shift_limit, shift[2];
  /* swing-foot placement (simulation.py _correct_swing_leg) */
  int swing_feedback, support_previous, swing_side, landed;
  double swing_blend_time, swing_since, landed_at;
  long ik_unreachable_ticks;
  double physics_time;   /* [s] wall time inside mj_step (gaitregen bench's unit) */
  long physics_steps;
  /* the pattern: pat[0] plain, pat[k] blended in over pat[k-1]; capacity grows as needed */
  int chain, capacity;
  Pattern* pat;
  /* the run's checks (experiment.py) */
  double liftoff_force, touchdown_force;
  int in_contact[2], track_max, nan_active;
  double max_err, max_true_err;
  /* the reference ticks' checks (gr_set_run_checks, gr_set_wake; experiment.py) */
  int ref_every, torso_body, floor_geom, sole_geom[2], skip_reference;
  double fall_pelvis_min, fall_min_cos_tilt, wake_threshold, wake_omega;
  double estimate_error[4];      /* sum of squares and maximum: position [m], velocity [m/s] */
  long estimate_samples;
  /* realism (simulation.py ClosedLoop: sensor noise rows, command delay, tick index) */
  int noise_on, noise_width;
  const double* noise_rows;      /* gr_set_noise: rows of ticks noise_first .. + noise_count - 1 */
  long noise_first, noise_count, tick_index;
  double encoder_quantum;
  int delay_ticks, delay_head;
  double* delayed;               /* delay_ticks x nu: the commands not yet applied (a ring) */
  int warning_count[mjNWARNING];
  /* the trace's capture (gr_set_capture): a row gathered at each reference tick run through */
  int capture_width, capture_capacity, capture_count;
  const int* capture_source;     /* capture_width (source, index) pairs: CAPTURE_* below */
  double* capture_rows;          /* capture_capacity x capture_width (the caller's array) */
  double capture_deadline_ns;    /* a reference tick at this log time [ns] or later returns */
  /* the last tick (loop_layout.py OUT) */
  double out[GR_O_COUNT];
} Loop;

static const double TWO_PI = 2.0 * M_PI;

/* Python's float % (sign of the divisor) */
static double pymod(double a, double b) {
  double mod = fmod(a, b);
  if (mod != 0.0) {
    if ((b < 0.0) != (mod < 0.0)) mod += b;
  } else {
    mod = copysign(0.0, b);
  }
  return mod;
}

/* np.clip(x, -1, 1) as ik.py writes it: 1.0 if x > 1.0 else max(x, -1.0) (NaN passes) */
static double clip1(double x) { return x > 1.0 ? 1.0 : (-1.0 > x ? -1.0 : x); }

/* Mirrors sensors.py quantise: to the nearest multiple of quantum, half up; 0 = unchanged */
static double quantise(double value, double quantum) {
  if (quantum <= 0.0) return value;
  return floor(value / quantum + 0.5) * quantum;
}

/* ---- pattern ------------------------------------------------------------------------------- */
/* Mirrors pattern.py GaitPattern.sample */
static void sample_plain(const Pattern* p, double t, double* row, int* support) {
  double position = (t - p->start_time) * p->samples_per_second;
  int grid = 0;
  if (position > 0.0) {
    int g = (int)(position + 1e-9);
    grid = g < p->last_index ? g : p->last_index;
  }
  int index = grid == p->last_index ? grid - 1 : grid;
  double weight = position - index;
  weight = weight > 0.0 ? weight : 0.0;    /* min(max(position - index, 0.0), 1.0) */
  weight = weight < 1.0 ? weight : 1.0;
  const double* below = p->columns + (long)index * NSAMPLED;
  const double* above = below + NSAMPLED;
  for (int j = 0; j < NSAMPLED; ++j) row[j] = below[j] + weight * (above[j] - below[j]);
  *support = p->support[grid];
}

/* Mirrors pattern.py Blend.sample */
static void sample_level(const Loop* L, int level, double t, double* row, int* support) {
  if (level == 0) {
    sample_plain(&L->pat[0], t, row, support);
    return;
  }
  const Pattern* p = &L->pat[level];
  if (t < p->blend_start - 1e-9) {
    sample_level(L, level - 1, t, row, support);
    return;
  }
  sample_plain(p, t, row, support);
  if (p->blend_duration <= 0.0 || t >= p->blend_start + p->blend_duration) return;
  double u = (t - p->blend_start) / p->blend_duration;
  double w = u * u * (3.0 - 2.0 * u);
  double old[NSAMPLED];
  int old_support;
  sample_level(L, level - 1, t, old, &old_support);
  for (int j = 0; j < NSAMPLED; ++j) row[j] = (1.0 - w) * old[j] + w * row[j];
}

/* Mirrors pattern.py RunningPattern.sample */
static void sample_pattern(Loop* L, double t, double* row, int* support) {
  if (L->chain > 0) {
    const Pattern* top = &L->pat[L->chain];
    if (t >= top->blend_start + top->blend_duration) {   /* blend over: drop the chain */
      L->pat[0] = *top;
      L->chain = 0;
    }
  }
  sample_level(L, L->chain, t, row, support);
}

/* ---- estimator kinematics and leg IK: _loop_legs.h (a fragment of this file) ---------- */
#include "_loop_legs.h"

/* ---- the tick ------------------------------------------------------------------------------ */
/* Mirrors simulation.py ClosedLoop._correct_swing_leg */
static void correct_swing_leg(Loop* L, double t, int support, double* ctrl, const double* left,
                              const double* right, const double* quat) {
  if (support != L->support_previous) {
    if (support != 0) {
      L->swing_side = support == 1 ? 1 : 0;
      L->swing_since = t;
      L->landed = 0;
    } else if (L->swing_side >= 0) {
      L->landed = 1;
      L->landed_at = t;
    }
    L->support_previous = support;
  }
  int side = L->swing_side;
  if (side < 0) return;
  double weight;
  if (!L->landed) {
    double x = (t - L->swing_since) / L->swing_blend_time;
    weight = x < 1.0 ? x : 1.0;
  } else {
    weight = 1.0 - (t - L->landed_at) / L->swing_blend_time;
    if (weight <= 0.0) {
      L->swing_side = -1;
      return;
    }
  }
  int stance = 1 - side;
  double w = quat[0], x = quat[1], y = quat[2], z = quat[3];
  double imu[9] = {1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                   2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                   2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)};
  double P[9];
  mat_mul(imu, L->imu_to_pelvis_R, P);
  const double* reference = stance == 0 ? left : right;
  const double* measured = L->ankles_from_pelvis[stance];
  double pelvis[3] = {reference[0] - measured[0], reference[1] - measured[1],
                      reference[2] - measured[2]};
  double angles[6];
  double offset = side == 0 ? L->hip_offset : -L->hip_offset;
  int identity = P[0] == 1.0 && P[1] == 0.0 && P[2] == 0.0 && P[3] == 0.0 && P[4] == 1.0 &&
                 P[5] == 0.0 && P[6] == 0.0 && P[7] == 0.0 && P[8] == 1.0;
  int reachable = identity ? upright_flat_leg(L, offset, pelvis, side == 0 ? left : right, angles)
                           : one_pose_leg(L, offset, pelvis, P, side == 0 ? left : right, angles);
  if (!reachable) return;
  double keep = 1.0 - weight;
  for (int i = 0; i < 6; ++i) {
    int index = L->leg_act[side][i];
    ctrl[index] = keep * ctrl[index] + weight * angles[i];
  }
}

/* Mirrors simulation.py ClosedLoop.tick (with ClosedLoop._zmp, feedback.py
 * ComFeedback.update_error_floats and ClosedLoop._leg_commands inlined, each block named) */
static void tick(Loop* L) {
  mjData* d = L->d;
  double* out = L->out;
  double t = d->time;
  double row[NSAMPLED];
  int support;
  sample_pattern(L, t, row, &support);
  const double* s = d->sensordata;
  double f_left = s[L->force_adr[0]], f_right = s[L->force_adr[1]];
  const double* quat = s + L->quat_adr;
  const double* left = row + GR_ROW_L_ANKLE_IN_WORLD;
  const double* right = row + GR_ROW_R_ANKLE_IN_WORLD;
  double encoders[MAX_JOINTS];
  for (int i = 0; i < L->n_enc; ++i) encoders[i] = s[L->enc_adr[i]];
  /* sensor noise (simulation.py ClosedLoop._measure; row layout sensors.py row_layout) */
  double quat_measured[4];
  const double* torques = NULL;
  out[GR_O_READINGS_VALID] = L->noise_on;
  if (L->noise_on) {
    const double* nrow = L->noise_rows + (L->tick_index - L->noise_first) * L->noise_width;
    const double* dq = nrow;
    const double* noise = nrow + 4;
    const double* fn = nrow + 4 + L->n_enc;
    torques = fn + 2;
    memcpy(out + GR_O_IMU_QUAT_TRUE, quat, 4 * sizeof(double));
    memcpy(out + GR_O_ENCODERS_TRUE, encoders, L->n_enc * sizeof(double));
    out[GR_O_FOOT_FORCE_TRUE] = f_left;
    out[GR_O_FOOT_FORCE_TRUE + 1] = f_right;
    double w1 = quat[0], x1 = quat[1], y1 = quat[2], z1 = quat[3];
    double w2 = dq[0], x2 = dq[1], y2 = dq[2], z2 = dq[3];
    quat_measured[0] = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2;
    quat_measured[1] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2;
    quat_measured[2] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2;
    quat_measured[3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2;
    quat = quat_measured;
    for (int i = 0; i < L->n_enc; ++i)
      encoders[i] = quantise(encoders[i], L->encoder_quantum) + noise[i];
    f_left = f_left + fn[0];
    f_right = f_right + fn[1];
    memcpy(out + GR_O_IMU_QUAT_MEASURED, quat, 4 * sizeof(double));
    memcpy(out + GR_O_ENCODERS_MEASURED, encoders, L->n_enc * sizeof(double));
  }
  /* measured ZMP (ClosedLoop._zmp) */
  double total = 0.0, zx = 0.0, zy = 0.0, wx = 0.0, wy = 0.0;
  double forces[2] = {f_left, f_right};
  for (int i = 0; i < 2; ++i) {
    double f = forces[i];
    L->cop_valid[i] = 0;
    if (f > L->min_support_force) {
      const double* ref = i == 0 ? left : right;
      const double* R = d->xmat + 9 * L->foot_body[i];
      const double* foot = d->xpos + 3 * L->foot_body[i];
      int adr = L->cop_adr[i];
      double v0 = s[adr] - foot[0], v1 = s[adr + 1] - foot[1], v2 = s[adr + 2] - foot[2];
      double cx = R[0] * v0 + R[3] * v1 + R[6] * v2;   /* R^T (cop - foot) */
      double cy = R[1] * v0 + R[4] * v1 + R[7] * v2;
      double sx = s[adr], sy = s[adr + 1];
      if (torques) {   /* the foot torques' noise: the CoP shifted by (-t_y, t_x) / f */
        double dx = -torques[2 * i + 1] / f, dy = torques[2 * i] / f;
        cx = cx + dx;
        cy = cy + dy;
        sx = sx + dx;
        sy = sy + dy;
      }
      L->cop_valid[i] = 1;
      L->cop[i][0] = cx;
      L->cop[i][1] = cy;
      zx += f * (ref[0] + cx);
      zy += f * (ref[1] + cy);
      wx += f * sx;
      wy += f * sy;
      total += f;
    }
  }
  int zmp_valid = total != 0.0;
  double zmp[2] = {0.0, 0.0}, zmp_sim[2] = {0.0, 0.0};   /* pattern's world, MuJoCo's */
  if (zmp_valid) {
    zmp[0] = zx / total;
    zmp[1] = zy / total;
    zmp_sim[0] = wx / total;
    zmp_sim[1] = wy / total;
  }
  double pos[3], vel[3], quat_used[4];
  estimate(L, quat, encoders, f_left, f_right, left, right, zmp_valid ? zmp : NULL, pos, vel,
           quat_used);
  const double* com_ref = row + GR_ROW_COM_IN_WORLD;
  const double* com_vel_ref = row + GR_ROW_COM_VELOCITY_IN_WORLD;
  const double* zmp_ref = row + GR_ROW_ZMP_REFERENCE_IN_WORLD;
  const double* pelvis_ref = row + GR_ROW_PELVIS_IN_WORLD;
  double px = pelvis_ref[0], py = pelvis_ref[1], pz = pelvis_ref[2];
  /* the tick's COM error, derived here only (simulation.py ClosedLoop.tick, TickState.com_error) */
  double err[2] = {pos[0] - com_ref[0], pos[1] - com_ref[1]};
  double zmp_mod[2] = {0.0, 0.0};
  if (L->feedback_enabled) {   /* feedback.py ComFeedback.update_error_floats */
    double ex = err[0], ey = err[1];
    zmp_mod[0] = zmp_ref[0] + L->kp * ex + L->kd * (vel[0] - com_vel_ref[0]);
    zmp_mod[1] = zmp_ref[1] + L->kp * ey + L->kd * (vel[1] - com_vel_ref[1]);
    if (zmp_valid) {
      double limit = L->shift_limit;
      for (int i = 0; i < 2; ++i) {
        double v = L->shift[i] + L->ki * (zmp[i] - zmp_mod[i]);
        L->shift[i] = v > limit ? limit : (-limit > v ? -limit : v);
      }
    }
    px += L->shift[0];
    py += L->shift[1];
  }
  /* simulation.py ClosedLoop._leg_commands */
  double pelvis[3] = {px, py, pz};
  double* ctrl = d->ctrl;
  for (int i = 0; i < L->nu; ++i) ctrl[i] = L->nominal[i];
  double angles[2][6];
  int ok_left = upright_flat_leg(L, L->hip_offset, pelvis, left, angles[0]);
  int ok_right = upright_flat_leg(L, -L->hip_offset, pelvis, right, angles[1]);
  if (!(ok_left && ok_right)) L->ik_unreachable_ticks += 1;
  for (int side = 0; side < 2; ++side)
    for (int i = 0; i < 6; ++i) ctrl[L->leg_act[side][i]] = angles[side][i];
  if (L->swing_feedback) correct_swing_leg(L, t, support, ctrl, left, right, quat_used);
  if (L->delay_ticks) {   /* simulation.py ClosedLoop.tick's FIFO: apply the oldest command */
    double* slot = L->delayed + (long)L->delay_head * L->nu;
    for (int i = 0; i < L->nu; ++i) {
      double computed = ctrl[i];
      ctrl[i] = slot[i];
      slot[i] = computed;
    }
    L->delay_head = (L->delay_head + 1) % L->delay_ticks;
  }

  out[GR_O_TIME] = t;
  memcpy(out + GR_O_REFERENCE, row, sizeof row);
  out[GR_O_SUPPORT] = support;
  memcpy(out + GR_O_POSITION, pos, sizeof pos);
  memcpy(out + GR_O_VELOCITY, vel, sizeof vel);
  memcpy(out + GR_O_COM_ERROR, err, sizeof err);
  out[GR_O_FEEDBACK_VALID] = L->feedback_enabled;
  memcpy(out + GR_O_ZMP_MODIFIED, zmp_mod, sizeof zmp_mod);
  memcpy(out + GR_O_PELVIS_SHIFT, L->shift, 2 * sizeof(double));
  out[GR_O_ZMP_VALID] = zmp_valid;
  memcpy(out + GR_O_ZMP_MEASURED_IN_WORLD, zmp, sizeof zmp);
  memcpy(out + GR_O_ZMP_IN_SIM, zmp_sim, sizeof zmp_sim);
  memcpy(out + GR_O_FOOT_FORCE, forces, sizeof forces);
  out[GR_O_PELVIS_COMMAND_IN_WORLD] = px;
  out[GR_O_PELVIS_COMMAND_IN_WORLD + 1] = py;
  out[GR_O_PELVIS_COMMAND_IN_WORLD + 2] = pz;

  struct timespec before, after;   /* the physics' own wall time: the bench's ratios */
  clock_gettime(CLOCK_MONOTONIC, &before);
  for (int i = 0; i < L->substeps; ++i) mj_step(L->m, d);
  clock_gettime(CLOCK_MONOTONIC, &after);
  L->physics_time += (double)(after.tv_sec - before.tv_sec) + 1e-9 * (double)(after.tv_nsec - before.tv_nsec);
  L->physics_steps += L->substeps;
  L->tick_index += 1;
}

/* Mirrors simulation.py SensorGuard.filter: non-finite readings back to their last finite ones; 1 if any was held */
static int guard_sensors(Loop* L) {
  const mjModel* m = L->m;
  double* s = L->d->sensordata;
  int n = m->nsensordata;
  double dot = 0.0;
  for (int i = 0; i < n; ++i) dot += s[i] * s[i];
  L->n_held = 0;
  if (!isfinite(dot)) {
    for (int k = 0; k < m->nsensor; ++k) {
      int adr = m->sensor_adr[k], dim = m->sensor_dim[k], bad = 0;
      for (int i = 0; i < dim; ++i) bad |= !isfinite(s[adr + i]);
      if (bad) {
        L->held[L->n_held++] = k;
        memcpy(s + adr, L->sensor_last + adr, dim * sizeof(double));
      }
    }
  }
  memcpy(L->sensor_last, s, n * sizeof(double));
  return L->n_held > 0;
}

/* ---- interface (compiled.py) ---------------------------------------------------------------- */
Loop* gr_new(void) { return (Loop*)calloc(1, sizeof(Loop)); }

void gr_free(Loop* L) {
  if (L) {
    free(L->pat);
    free(L->delayed);
  }
  free(L);
}

/* the sensor noise rows (noise_width each) of ticks first .. first + count - 1; the array must
 * live until the next call (compiled.py keeps it) */
void gr_set_noise(Loop* L, const double* rows, long first, long count) {
  L->noise_rows = rows;
  L->noise_first = first;
  L->noise_count = count;
}

/* Mirrors sensors.py first_order_filter: y[k] = u[k] + leak y[k-1] down each of the ``cols``
 * columns of the row-major (n, cols) u, y[-1] = start[column]; the same two operations a step
 * (no fused multiply-add: cbuild.C_FLAGS), so the floats are the Python recursion's. Used by
 * sensors.py SensorNoise for the attitude filter's drift (1000 rows of 3 a chunk). */
void gr_first_order_filter(const double* u, long n, long cols, double leak, const double* start,
                           double* y) {
  const double* previous = start;   /* row by row: the columns' recursions side by side */
  for (long i = 0; i < n; ++i) {
    for (long j = 0; j < cols; ++j) y[j] = u[j] + leak * previous[j];
    previous = y;
    u += cols;
    y += cols;
  }
}

#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "gr_fw_write writes little-endian numbers as they are in memory (MCAP and protobuf are)"
#endif

/* ---- The state frames of captured rows, written up to the open chunk's message records ----
 * (trace/writer.py RowWriter, for experiment.py _StateRecorder.flush.) For each row from the
 * cursor on: its computed columns (ops), its frame shape (the ZMP flag column, the support
 * column, the /tf stamp's length) and that shape's template (registered by the caller on
 * GR_FW_NEED_TEMPLATE), then its message records one at a time into ``staged``, each with its
 * MessageIndex entry (log time, offset in the chunk), closing the chunk where TraceWriter would
 * for the same records written by StateFrame: by size before a record (a frame that does not
 * fit whole is checked record by record) and by time after each. The call returns at a close
 * (GR_FW_CLOSE: the caller adds what is staged, closes the chunk and calls again; or, for a
 * close by time, GR_FW_CLOSE_THEN: the rest of that frame is staged as well, for the chunk
 * after it) and when the rows are done; its counters and cursor are outputs the caller commits
 * once what is staged is in the chunk, so a call whose staging is dropped (an interrupt before
 * it is added) is repeated from the same state. io[] as trace/writer.py _IO. */
#define GR_FW_TEMPLATES 256
#define GR_FW_RECORDS 16
#define GR_FW_CHANNELS 32
#define GR_FW_SUPPORTS 8
#define GR_FW_STAMP 24
#define GR_FW_OPS 256
enum { GR_FW_DONE = 0, GR_FW_CLOSE = 1, GR_FW_NEED_TEMPLATE = 2, GR_FW_FULL = 3,
       GR_FW_CLOSE_THEN = 4, GR_FW_BAD_TIME = -1, GR_FW_BAD_SUPPORT = -2 };
enum { IO_CHUNK_SIZE, IO_INTERVAL, IO_CHUNK_BYTES, IO_CHUNK_MESSAGES, IO_HAS_LATEST, IO_LATEST,
       IO_HAS_ON_DISK, IO_ON_DISK, IO_FRAME, IO_RECORD, IO_EXCEED,
       IO_OUT = 16,   /* the same eleven from IO_OUT + IO_CHUNK_BYTES on, as they are after */
       IO_STAGED = 32, IO_STAGED_MESSAGES, IO_FIRST_NS, IO_LAST_NS, IO_ORDERED, IO_NEED_FLAG,
       IO_NEED_SUPPORT, IO_NEED_STAMP, IO_FRAMES_DONE,
       IO_ORDER = 48, IO_COUNT = IO_ORDER + GR_FW_CHANNELS,
       IO_SEQUENCE = IO_COUNT + GR_FW_CHANNELS, IO_SEQUENCE_OUT = IO_SEQUENCE + GR_FW_RECORDS,
       /* GR_FW_CLOSE_THEN: what was staged after the close (the rest of the frame it came in) */
       IO_THEN = IO_SEQUENCE_OUT + GR_FW_RECORDS,   /* staged, messages, first, last, ordered */
       IO_CLOSE_LATEST = IO_THEN + 5, /* IO_THEN + 6: where its entries start [bytes] */
       IO_THEN_ORDER = IO_THEN + 8,
       IO_THEN_COUNT = IO_THEN_ORDER + GR_FW_CHANNELS, IO_SIZE = IO_THEN_COUNT + GR_FW_CHANNELS };

typedef struct {
  unsigned char* bytes;
  long size, n_values, n_times, n_records, n_stamps, stamp_length;
  long *value_index, *byte_offset, *time_offset, *stamp_offset;
  long record_at[GR_FW_RECORDS + 1], channel[GR_FW_RECORDS], slot[GR_FW_RECORDS];
} FwTemplate;

typedef struct {
  long time_col, support_col, flag_col, n_supports, n_ops;
  int op_kind[GR_FW_OPS];
  long op_out[GR_FW_OPS], op_a[GR_FW_OPS], op_b[GR_FW_OPS];
  double op_w[GR_FW_OPS];
  int template_of[2][GR_FW_SUPPORTS][GR_FW_STAMP];
  FwTemplate templates[GR_FW_TEMPLATES];
  int n_templates;
  long chunk_size, capacity, index_capacity, scratch_capacity;
  unsigned char *staged, *scratch;
  unsigned long long* index;   /* [GR_FW_CHANNELS][index_capacity][2] */
  unsigned long long* packed;  /* [index_capacity][2]: a call's entries, channel after channel */
} FrameWriter;

static long* fw_copy_longs(const long* from, long n) {
  long* to = malloc((size_t)(n > 0 ? n : 1) * sizeof(long));
  if (to && n > 0) memcpy(to, from, (size_t)n * sizeof(long));
  return to;
}

static void fw_template_free(FwTemplate* T) {
  free(T->bytes); free(T->value_index); free(T->byte_offset); free(T->time_offset);
  free(T->stamp_offset);
}

void gr_fw_free(FrameWriter* W) {
  if (!W) return;
  for (int i = 0; i < W->n_templates; ++i) fw_template_free(&W->templates[i]);
  free(W->staged); free(W->scratch); free(W->index); free(W->packed); free(W);
}

/* Room for what a chunk of ``chunk_size`` bytes and a frame of ``frame`` bytes may stage:
 * 0, or -1 out of memory. Every message record is at least 31 bytes: that bounds the entries. */
static int fw_reserve(FrameWriter* W, long frame) {
  long capacity = W->chunk_size + 2 * frame + 4096, scratch_capacity = frame + 4096;
  if (capacity < W->capacity) capacity = W->capacity;   /* they only grow */
  if (scratch_capacity < W->scratch_capacity) scratch_capacity = W->scratch_capacity;
  if (capacity == W->capacity && scratch_capacity == W->scratch_capacity) return 0;
  unsigned char* staged = realloc(W->staged, (size_t)capacity);
  if (!staged) return -1;
  W->staged = staged;
  unsigned char* scratch = realloc(W->scratch, (size_t)scratch_capacity);
  if (!scratch) return -1;
  W->scratch = scratch;
  W->scratch_capacity = scratch_capacity;
  long entries = capacity / 31 + 1;
  unsigned long long* index = realloc(W->index, (size_t)GR_FW_CHANNELS * entries * 2 * 8);
  if (!index) return -1;
  W->index = index;
  unsigned long long* packed = realloc(W->packed, (size_t)entries * 2 * 8);
  if (!packed) return -1;
  W->packed = packed;
  W->capacity = capacity;
  W->index_capacity = entries;
  return 0;
}

/* A writer for rows of frames: the columns of the time [s], the support (an integer below
 * n_supports) and the ZMP flag (non-zero: present); ops run on each row first, in order:
 * kind 0: out = a - w b; kind 1: out = (a - b) w; kind 2: out = a. NULL if a count is out of
 * range or out of memory. */
FrameWriter* gr_fw_new(long chunk_size, long time_col, long support_col, long flag_col,
                       long n_supports, long n_ops, const int* kind, const long* out,
                       const long* a, const long* b, const double* w) {
  if (n_supports < 1 || n_supports > GR_FW_SUPPORTS || n_ops < 0 || n_ops > GR_FW_OPS ||
      chunk_size < 1 || time_col < 0 || support_col < 0 || flag_col < 0)
    return NULL;
  for (long i = 0; i < n_ops; ++i)
    if (out[i] < 0 || a[i] < 0 || b[i] < 0 || kind[i] < 0 || kind[i] > 2) return NULL;
  FrameWriter* W = calloc(1, sizeof(FrameWriter));
  if (!W) return NULL;
  W->chunk_size = chunk_size;
  W->time_col = time_col;
  W->support_col = support_col;
  W->flag_col = flag_col;
  W->n_supports = n_supports;
  W->n_ops = n_ops;
  for (long i = 0; i < n_ops; ++i) {
    W->op_kind[i] = kind[i];
    W->op_out[i] = out[i];
    W->op_a[i] = a[i];
    W->op_b[i] = b[i];
    W->op_w[i] = w[i];
  }
  memset(W->template_of, 0xff, sizeof(W->template_of));   /* -1: none yet */
  if (fw_reserve(W, 16384) != 0) {   /* frames up to 16 KiB without moving the buffers */
    gr_fw_free(W);
    return NULL;
  }
  return W;
}

/* The template of frames of shape (flag, support, stamp_length): ``bytes`` (size) with the
 * row's values[value_index[j]] at byte_offset[j], the time at each time_offset, n_records
 * message records from record_at[r] (record_at[n_records] = size), of channel[r], their
 * sequences from the caller's sequence slot[r], the /tf stamp at each stamp_offset. Returns
 * its number, or -1 (an offset outside the frame, a count out of range, out of memory). */
int gr_fw_template(FrameWriter* W, long flag, long support, long stamp_length,
                   const unsigned char* bytes, long size, const long* value_index,
                   const long* byte_offset, long n_values, const long* time_offset, long n_times,
                   const long* record_at, const long* channel, const long* slot, long n_records,
                   const long* stamp_offset, long n_stamps) {
  if (W->n_templates >= GR_FW_TEMPLATES || flag < 0 || flag > 1 || support < 0 ||
      support >= W->n_supports || stamp_length < 0 || stamp_length >= GR_FW_STAMP ||
      n_records < 1 || n_records > GR_FW_RECORDS || size < 1)
    return -1;
  for (long j = 0; j < n_values; ++j)
    if (value_index[j] < 0 || byte_offset[j] < 0 || byte_offset[j] + 8 > size) return -1;
  for (long t = 0; t < n_times; ++t)
    if (time_offset[t] < 0 || time_offset[t] + 8 > size) return -1;
  for (long s = 0; s < n_stamps; ++s)
    if (stamp_offset[s] < 0 || stamp_offset[s] + stamp_length > size) return -1;
  if (record_at[0] != 0 || record_at[n_records] != size) return -1;
  for (long r = 0; r < n_records; ++r)
    if (record_at[r + 1] - record_at[r] < 31 || channel[r] < 0 || channel[r] >= GR_FW_CHANNELS ||
        slot[r] < 0 || slot[r] >= GR_FW_RECORDS)
      return -1;
  if (fw_reserve(W, size) != 0) return -1;
  FwTemplate* T = &W->templates[W->n_templates];
  memset(T, 0, sizeof(*T));
  T->bytes = malloc((size_t)size);
  T->value_index = fw_copy_longs(value_index, n_values);
  T->byte_offset = fw_copy_longs(byte_offset, n_values);
  T->time_offset = fw_copy_longs(time_offset, n_times);
  T->stamp_offset = fw_copy_longs(stamp_offset, n_stamps);
  if (!T->bytes || !T->value_index || !T->byte_offset || !T->time_offset || !T->stamp_offset) {
    fw_template_free(T);
    return -1;
  }
  memcpy(T->bytes, bytes, (size_t)size);
  T->size = size;
  T->n_values = n_values;
  T->n_times = n_times;
  T->n_records = n_records;
  T->n_stamps = n_stamps;
  T->stamp_length = stamp_length;
  for (long r = 0; r <= n_records; ++r) T->record_at[r] = record_at[r];
  for (long r = 0; r < n_records; ++r) {
    T->channel[r] = channel[r];
    T->slot[r] = slot[r];
  }
  W->template_of[flag][support][stamp_length] = W->n_templates;
  return W->n_templates++;
}

unsigned char* gr_fw_staged(FrameWriter* W) { return W->staged; }
unsigned long long* gr_fw_packed(FrameWriter* W) { return W->packed; }
long gr_fw_index_capacity(FrameWriter* W) { return W->index_capacity; }
long gr_fw_capacity(FrameWriter* W) { return W->capacity; }
long gr_fw_io_size(void) { return IO_SIZE; }

static int fw_varint(unsigned long long value, unsigned char* out) {
  int n = 0;
  while (value > 0x7F) {
    out[n++] = (unsigned char)((value & 0x7F) | 0x80);
    value >>= 7;
  }
  out[n++] = (unsigned char)value;
  return n;
}

/* wire.timestamp_field: a FrameTransform's timestamp field for a log time [ns] >= 0 */
static int fw_stamp(long long ns, unsigned char* field) {
  unsigned char body[24];
  int n = 0;
  long long seconds = ns / 1000000000LL, nanos = ns % 1000000000LL;
  if (seconds) {
    body[n++] = 0x08;
    n += fw_varint((unsigned long long)seconds, body + n);
  }
  if (nanos) {
    body[n++] = 0x10;
    n += fw_varint((unsigned long long)nanos, body + n);
  }
  field[0] = 0x0a;
  int head = 1 + fw_varint((unsigned long long)n, field + 1);
  memcpy(field + head, body, (size_t)n);
  return head + n;
}

int gr_fw_write(FrameWriter* W, double* rows, long k, long stride, long long* io) {
  const long long chunk_size = io[IO_CHUNK_SIZE], interval = io[IO_INTERVAL];
  long long chunk_bytes = io[IO_CHUNK_BYTES], chunk_messages = io[IO_CHUNK_MESSAGES];
  long long has_latest = io[IO_HAS_LATEST], latest = io[IO_LATEST];
  long long has_on_disk = io[IO_HAS_ON_DISK], on_disk = io[IO_ON_DISK];
  long long frame = io[IO_FRAME], record = io[IO_RECORD], exceed = io[IO_EXCEED];
  long long done = 0, close_latest = 0, staged = 0;
  /* what is staged, before a close (0) and after it (1, GR_FW_CLOSE_THEN) */
  long long start[2] = {0, 0}, messages[2] = {0, 0}, first_ns[2] = {0, 0}, last_ns[2] = {0, 0};
  long long ordered[2] = {0, 0};
  long long* order[2] = {io + IO_ORDER, io + IO_THEN_ORDER};
  long long sequence[GR_FW_RECORDS], count[2][GR_FW_CHANNELS];
  int part = 0;
  memcpy(sequence, io + IO_SEQUENCE, sizeof(sequence));
  memset(count, 0, sizeof(count));
  int status = GR_FW_DONE;
  while (frame < k) {
    double* row = rows + frame * stride;
    for (long i = 0; i < W->n_ops; ++i) {   /* the computed columns (the same if run twice) */
      double a = row[W->op_a[i]], b = row[W->op_b[i]], w = W->op_w[i];
      row[W->op_out[i]] = W->op_kind[i] == 0 ? a - w * b : W->op_kind[i] == 1 ? (a - b) * w : a;
    }
    double t = row[W->time_col];
    if (!(isfinite(t) && t >= 0.0 && t * 1e9 < 9.2e18)) {   /* a log time [ns] in int64 */
      status = GR_FW_BAD_TIME;
      break;
    }
    long long ns = (long long)nearbyint(t * 1e9);   /* Python's round(): half to even */
    unsigned char stamp[GR_FW_STAMP];
    int stamp_length = fw_stamp(ns, stamp);
    int flag = row[W->flag_col] != 0.0;
    double side = row[W->support_col];
    if (!(side > -1.0 && side < (double)W->n_supports)) {
      status = GR_FW_BAD_SUPPORT;
      break;
    }
    long support = (long)side;   /* numpy's astype(int): toward zero */
    int id = stamp_length < GR_FW_STAMP ? W->template_of[flag][support][stamp_length] : -1;
    if (id < 0) {
      io[IO_NEED_FLAG] = flag;
      io[IO_NEED_SUPPORT] = support;
      io[IO_NEED_STAMP] = stamp_length;
      status = GR_FW_NEED_TEMPLATE;
      break;
    }
    const FwTemplate* T = &W->templates[id];
    unsigned char* frame_bytes = W->scratch;
    memcpy(frame_bytes, T->bytes, (size_t)T->size);
    for (long j = 0; j < T->n_values; ++j)
      memcpy(frame_bytes + T->byte_offset[j], row + T->value_index[j], sizeof(double));
    for (long j = 0; j < T->n_times; ++j) memcpy(frame_bytes + T->time_offset[j], &t, sizeof(double));
    for (long j = 0; j < T->n_stamps; ++j)
      memcpy(frame_bytes + T->stamp_offset[j], stamp, (size_t)stamp_length);
    if (record == 0) exceed = chunk_bytes + T->size > chunk_size;
    int closing = 0;
    while (record < T->n_records) {
      long at = T->record_at[record], length = T->record_at[record + 1] - at;
      if (exceed && chunk_messages && chunk_bytes + length > chunk_size) {
        status = GR_FW_CLOSE;   /* by size, before this record */
        break;
      }
      if (staged + length > W->capacity) {
        status = GR_FW_FULL;
        break;
      }
      unsigned char* out = W->staged + staged;
      memcpy(out, frame_bytes + at, (size_t)length);
      unsigned int number = (unsigned int)sequence[T->slot[record]]++;
      memcpy(out + 11, &number, 4);
      memcpy(out + 15, &ns, 8);
      memcpy(out + 23, &ns, 8);
      long c = T->channel[record];
      if (count[part][c] == 0) order[part][ordered[part]++] = c;
      unsigned long long* entry =
          W->index + ((size_t)c * W->index_capacity + count[0][c] + count[1][c]) * 2;
      entry[0] = (unsigned long long)ns;
      entry[1] = (unsigned long long)chunk_bytes;
      ++count[part][c];
      if (!messages[part]) {
        first_ns[part] = last_ns[part] = ns;
      } else {
        if (ns < first_ns[part]) first_ns[part] = ns;
        if (ns > last_ns[part]) last_ns[part] = ns;
      }
      ++messages[part];
      ++chunk_messages;
      chunk_bytes += length;
      staged += length;
      ++record;
      if (!has_latest || ns > latest) {   /* TraceWriter._after_add */
        latest = ns;
        has_latest = 1;
      }
      if (!has_on_disk) {
        on_disk = ns;
        has_on_disk = 1;
      } else if (interval >= 0 && latest - on_disk >= interval) {
        /* by time, after this record. The rest of the frame goes into the next chunk, staged
         * here as the close leaves it (empty, on disk up to the latest time) when it cannot
         * close that chunk in turn: it fits in it whole and comes at that latest time. */
        long rest = T->record_at[T->n_records] - T->record_at[record];
        if (part == 0 && interval > 0 && rest <= chunk_size && staged + rest <= W->capacity) {
          part = 1;
          start[1] = staged;
          close_latest = latest;
          chunk_bytes = chunk_messages = 0;
          on_disk = latest;
          continue;
        }
        closing = 1;
        break;
      }
    }
    if (record == T->n_records) {
      record = 0;
      ++frame;
      ++done;
    }
    if (closing) status = GR_FW_CLOSE;
    if (part == 1 && status == GR_FW_DONE) status = GR_FW_CLOSE_THEN;
    if (status != GR_FW_DONE) break;
  }
  io[IO_OUT + IO_CHUNK_BYTES] = chunk_bytes;
  io[IO_OUT + IO_CHUNK_MESSAGES] = chunk_messages;
  io[IO_OUT + IO_HAS_LATEST] = has_latest;
  io[IO_OUT + IO_LATEST] = latest;
  io[IO_OUT + IO_HAS_ON_DISK] = has_on_disk;
  io[IO_OUT + IO_ON_DISK] = on_disk;
  io[IO_OUT + IO_FRAME] = frame;
  io[IO_OUT + IO_RECORD] = record;
  io[IO_OUT + IO_EXCEED] = exceed;
  io[IO_STAGED] = part == 1 ? start[1] : staged;
  io[IO_STAGED_MESSAGES] = messages[0];
  io[IO_FIRST_NS] = first_ns[0];
  io[IO_LAST_NS] = last_ns[0];
  io[IO_ORDERED] = ordered[0];
  io[IO_FRAMES_DONE] = done;
  io[IO_THEN] = part == 1 ? staged - start[1] : 0;
  io[IO_THEN + 1] = messages[1];
  io[IO_THEN + 2] = first_ns[1];
  io[IO_THEN + 3] = last_ns[1];
  io[IO_THEN + 4] = ordered[1];
  io[IO_CLOSE_LATEST] = close_latest;
  long long before = 0;   /* bytes of the entries before the close's */
  for (long i = 0; i < ordered[0]; ++i) before += 16 * count[0][order[0][i]];
  io[IO_THEN + 6] = before;
  /* each part's entries, channel after channel in its order; the part after the close after
   * those of the part before it */
  unsigned long long* packed = W->packed;
  long long* counts[2] = {io + IO_COUNT, io + IO_THEN_COUNT};
  for (int p = 0; p < 2; ++p)
    for (long i = 0; i < ordered[p]; ++i) {
      long c = order[p][i];
      counts[p][i] = count[p][c];
      memcpy(packed,
             W->index + ((size_t)c * W->index_capacity + (p == 1 ? count[0][c] : 0)) * 2,
             (size_t)count[p][c] * 16);
      packed += count[p][c] * 2;
    }
  memcpy(io + IO_SEQUENCE_OUT, sequence, sizeof(sequence));
  return status;
}

double* gr_out(Loop* L) { return L->out; }

/* the sizes of the shared arrays this file was built with (loop_layout.py, checked by
 * compiled.py at load time): ints, doubles, pattern row, out[], stats */
void gr_layout(int* sizes) {
  sizes[0] = GR_I_COUNT;
  sizes[1] = GR_D_COUNT;
  sizes[2] = GR_ROW_COUNT;
  sizes[3] = GR_O_COUNT;
  sizes[4] = GR_S_COUNT;
}

/* ints (GR_I_COUNT) and doubles (GR_D_COUNT): laid out as loop_layout.py INTS and DOUBLES.
 * Returns 0, or a negative code for a configuration this file cannot hold. */
int gr_setup(Loop* L, const mjModel* m, mjData* d, const int* ints, const double* doubles,
             const double* nominal, double* sensor_last, int* held) {
  L->m = m;
  L->d = d;
  L->nu = m->nu;
  L->nominal = nominal;
  L->sensor_last = sensor_last;
  L->held = held;
  L->substeps = ints[GR_I_SUBSTEPS];
  L->quat_adr = ints[GR_I_QUAT_ADR];
  for (int s = 0; s < 2; ++s) {
    L->force_adr[s] = ints[GR_I_FORCE_ADR + s];
    L->cop_adr[s] = ints[GR_I_COP_ADR + s];
    L->foot_body[s] = ints[GR_I_FOOT_BODY + s];
    L->ankle_joint[s] = ints[GR_I_ANKLE_JOINT + s];
    for (int i = 0; i < 6; ++i) L->leg_act[s][i] = ints[GR_I_LEG_ACT + 6 * s + i];
  }
  L->pelvis_body = ints[GR_I_PELVIS_BODY];
  L->window_len = ints[GR_I_WINDOW_LEN];
  L->feedback_enabled = ints[GR_I_FEEDBACK_ENABLED];
  L->swing_feedback = ints[GR_I_SWING_FEEDBACK];
  L->n_enc = ints[GR_I_N_ENC];
  L->nj = ints[GR_I_NJ];
  if (L->n_enc < 0 || L->n_enc > MAX_JOINTS || L->window_len > MAX_WINDOW || L->window_len < 1 ||
      L->nj < 2 || L->nj > MAX_JOINTS)
    return -1;
  for (int i = 0; i < L->n_enc; ++i) L->enc_adr[i] = ints[GR_I_ENC_ADR + i];
  for (int j = 0; j < L->nj; ++j) {
    L->parent[j] = ints[GR_I_JOINT_PARENT + j];
    L->type[j] = ints[GR_I_JOINT_TYPE + j];
    L->enc[j] = ints[GR_I_JOINT_ENCODER + j];
  }
  L->dt = doubles[GR_D_DT];
  L->kp = doubles[GR_D_KP];
  L->kd = doubles[GR_D_KD];
  L->ki = doubles[GR_D_KI];
  L->shift_limit = doubles[GR_D_SHIFT_LIMIT];
  L->swing_blend_time = doubles[GR_D_SWING_BLEND_TIME];
  L->min_support_force = doubles[GR_D_MIN_SUPPORT_FORCE];
  L->liftoff_force = doubles[GR_D_LIFTOFF_FORCE];
  L->touchdown_force = doubles[GR_D_TOUCHDOWN_FORCE];
  L->hip_offset = doubles[GR_D_HIP_OFFSET];
  double a = doubles[GR_D_THIGH_LENGTH], b = doubles[GR_D_SHANK_LENGTH];
  L->a_sq = a * a;
  L->b_sq = b * b;
  L->two_ab = 2.0 * a * b;
  L->minus_a = -a;
  for (int i = 0; i < 4; ++i) L->imu_to_pelvis_q[i] = doubles[GR_D_IMU_TO_PELVIS_Q + i];
  for (int i = 0; i < 9; ++i) L->imu_to_pelvis_R[i] = doubles[GR_D_IMU_TO_PELVIS_R + i];
  for (int j = 0; j < L->nj; ++j) {
    for (int i = 0; i < 3; ++i) L->axis[j][i] = doubles[GR_D_JOINT_AXIS + 3 * j + i];
    for (int i = 0; i < 9; ++i) L->place_R[j][i] = doubles[GR_D_JOINT_PLACE_R + 9 * j + i];
    for (int i = 0; i < 3; ++i) L->place_p[j][i] = doubles[GR_D_JOINT_PLACE_P + 3 * j + i];
    L->mass[j] = doubles[GR_D_JOINT_MASS + j];
    for (int i = 0; i < 3; ++i) L->lever[j][i] = doubles[GR_D_JOINT_LEVER + 3 * j + i];
  }
  L->noise_on = ints[GR_I_NOISE_ON];
  L->noise_width = ints[GR_I_NOISE_WIDTH];
  L->tick_index = ints[GR_I_TICK_INDEX];
  L->encoder_quantum = doubles[GR_D_ENCODER_QUANTUM];
  L->tilt_gain = doubles[GR_D_TILT_GAIN];
  L->tilt_support_force = doubles[GR_D_TILT_SUPPORT_FORCE];
  L->tilt_offset[0] = doubles[GR_D_TILT_OFFSET];
  L->tilt_offset[1] = doubles[GR_D_TILT_OFFSET + 1];
  L->estimator_kind = ints[GR_I_ESTIMATOR_KIND];
  if (L->estimator_kind < 0 || L->estimator_kind > 1) return -1;
  for (int i = 0; i < 5; ++i) {
    L->kf_b[i] = doubles[GR_D_KALMAN_B + i];
    for (int j = 0; j < 5; ++j) {
      L->kf_a[i][j] = doubles[GR_D_KALMAN_A + 5 * i + j];
      L->kf_q[i][j] = doubles[GR_D_KALMAN_Q + 5 * i + j];
      L->kf_p[i][j] = doubles[GR_D_KALMAN_P + 5 * i + j];
    }
  }
  for (int r = 0; r < 2; ++r) {
    L->kf_r[r] = doubles[GR_D_KALMAN_R + r];
    for (int j = 0; j < 5; ++j) L->kf_h[r][j] = doubles[GR_D_KALMAN_H + 5 * r + j];
  }
  L->kf_z_gain = doubles[GR_D_KALMAN_Z_GAIN];
  L->kf_ankle_height = doubles[GR_D_KALMAN_ANKLE_HEIGHT];
  for (int i = 0; i < 3; ++i) L->kf_flat[i] = doubles[GR_D_KALMAN_FLAT + i];
  L->kf_started = 0;
  L->delay_ticks = ints[GR_I_DELAY_TICKS];
  if (L->delay_ticks < 0 || (L->noise_on && L->noise_width != 10 + L->n_enc)) return -1;
  free(L->delayed);
  L->delayed = NULL;
  L->delay_head = 0;
  if (L->delay_ticks) {   /* the first ticks apply the command the loop starts with */
    L->delayed = (double*)malloc((size_t)L->delay_ticks * L->nu * sizeof(double));
    if (!L->delayed) return -2;
    for (int k = 0; k < L->delay_ticks; ++k)
      memcpy(L->delayed + (long)k * L->nu, d->ctrl, L->nu * sizeof(double));
  }
  L->weights[0] = L->weights[1] = 0.5;
  L->support_previous = -1;
  L->swing_side = -1;
  for (int i = 0; i < mjNWARNING; ++i) L->warning_count[i] = d->warning[i].number;
  memcpy(L->sensor_last, d->sensordata, m->nsensordata * sizeof(double));
  return 0;
}

/* level 0: the plain pattern; level k >= 1: blended in from blend_start over blend_duration */
int gr_set_pattern(Loop* L, int level, const double* columns, const signed char* support,
                   int count, double start_time, double samples_per_second, double blend_start,
                   double blend_duration) {
  if (level < 0 || count < 2) return -1;
  if (level >= L->capacity) {
    int capacity = L->capacity ? 2 * L->capacity : 8;
    while (capacity <= level) capacity *= 2;
    Pattern* grown = (Pattern*)realloc(L->pat, capacity * sizeof(Pattern));
    if (!grown) return -2;
    L->pat = grown;
    L->capacity = capacity;
  }
  Pattern* p = &L->pat[level];
  p->columns = columns;
  p->support = support;
  p->start_time = start_time;
  p->samples_per_second = samples_per_second;
  p->last_index = count - 1;
  p->blend_start = blend_start;
  p->blend_duration = blend_duration;
  L->chain = level;
  return 0;
}

/* what the Python loop changes between calls: contact states of the step detector, whether the
 * maxima are tracked (not after a fall), whether a non-finite estimate run is open */
/* The run's reference-tick checks (experiment.py): ticks per reference period, the fall
 * detector's bodies, geoms and limits (contacts.py FallDetector). */
void gr_set_run_checks(Loop* L, int ref_every, int torso_body, int floor_geom, int left_sole,
                       int right_sole, double pelvis_min_height, double min_cos_tilt) {
  L->ref_every = ref_every > 0 ? ref_every : 1;   /* 0 (never set): no reference checks */
  L->torso_body = torso_body;
  L->floor_geom = floor_geom;
  L->sole_geom[0] = left_sole;
  L->sole_geom[1] = right_sole;
  L->fall_pelvis_min = pelvis_min_height;
  L->fall_min_cos_tilt = min_cos_tilt;
}

/* skip_reference 1: gr_advance runs through the reference ticks that need no Python (no fall
 * candidate, COM-error measure below threshold: regeneration.py Regenerator.due's measures are
 * at most max(|e|, |(e_x + ev_x / omega, e_y)|)); 0: the caller stops at each itself.
 * threshold [m] (inf: no regeneration), omega [1/s] the LIP's sqrt(g / z). */
void gr_set_wake(Loop* L, int skip_reference, double threshold, double omega) {
  L->skip_reference = skip_reference;
  L->wake_threshold = threshold;
  L->wake_omega = omega;
}

/* The trace's capture (experiment.py _StateRecorder): with capacity > 0, at each reference tick
 * gr_advance runs through without returning, a row of ``width`` doubles is gathered into
 * ``rows`` (capacity x width, alive until the next call): element j is
 * source[2j]'s array at index source[2j + 1] (the CAPTURE_* arrays, after the tick's physics
 * and mj_subtreeVel, as the Python loop reads them at a reference tick it sees). Once
 * the last slot is filled, or at a row from gr_set_capture_deadline's time on, gr_advance
 * returns after that tick (EVENT_CAPTURE: the rows want writing out, the tick nothing else), so
 * no row is lost and none waits past the deadline;
 * gr_capture_count and gr_clear_capture hand them over. capacity 0: off. Returns 0, or -1 for an index out of its
 * array. */
enum {
  CAPTURE_OUT = 0, CAPTURE_SENSORDATA, CAPTURE_CTRL, CAPTURE_ACT_DOT, CAPTURE_ACTUATOR_FORCE,
  CAPTURE_XPOS, CAPTURE_XQUAT, CAPTURE_SUBTREE_COM, CAPTURE_SUBTREE_LINVEL, CAPTURE_ZERO,
  CAPTURE_SOURCES
};

static const double capture_zero = 0.0;

static const double* capture_array(const Loop* L, int source, long* size) {
  const mjModel* m = L->m;
  const mjData* d = L->d;
  switch (source) {
    case CAPTURE_OUT: *size = GR_O_COUNT; return L->out;
    case CAPTURE_SENSORDATA: *size = m->nsensordata; return d->sensordata;
    case CAPTURE_CTRL: *size = m->nu; return d->ctrl;
    case CAPTURE_ACT_DOT: *size = m->na; return d->act_dot;
    case CAPTURE_ACTUATOR_FORCE: *size = m->nu; return d->actuator_force;
    case CAPTURE_XPOS: *size = 3L * m->nbody; return d->xpos;
    case CAPTURE_XQUAT: *size = 4L * m->nbody; return d->xquat;
    case CAPTURE_SUBTREE_COM: *size = 3L * m->nbody; return d->subtree_com;
    case CAPTURE_SUBTREE_LINVEL: *size = 3L * m->nbody; return d->subtree_linvel;
    case CAPTURE_ZERO: *size = 1; return &capture_zero;
    default: *size = 0; return NULL;
  }
}

int gr_set_capture(Loop* L, const int* source, int width, double* rows, int capacity) {
  for (int j = 0; j < width && capacity > 0; ++j) {
    long size;
    const double* array = capture_array(L, source[2 * j], &size);
    if (!array || source[2 * j + 1] < 0 || source[2 * j + 1] >= size) return -1;
  }
  L->capture_source = source;
  L->capture_width = width;
  L->capture_rows = rows;
  L->capture_capacity = capacity > 0 ? capacity : 0;
  L->capture_count = 0;
  L->capture_deadline_ns = -INFINITY;
  return 0;
}

/* the log time [ns] (the tick's time x 1e9, rounded half to even as Python's round) from which
 * a captured reference tick returns (EVENT_CAPTURE; -inf: every one) */
void gr_set_capture_deadline(Loop* L, double deadline_ns) { L->capture_deadline_ns = deadline_ns; }

/* the rows waiting (at the front of gr_set_capture's array) */
int gr_capture_count(const Loop* L) { return L->capture_count; }

/* the rows waiting dropped (written by the caller): the next one goes to the front */
void gr_clear_capture(Loop* L) { L->capture_count = 0; }

static void capture(Loop* L) {
  double* row = L->capture_rows + (long)L->capture_count * L->capture_width;
  const int* source = L->capture_source;
  for (int j = 0; j < L->capture_width; ++j) {
    long size;
    row[j] = capture_array(L, source[2 * j], &size)[source[2 * j + 1]];
  }
  L->capture_count += 1;
}

/* a row of the present state, now (a reference tick the Python loop sees); 0, or -1 if full or
 * off */
int gr_capture_now(Loop* L) {
  if (L->capture_count >= L->capture_capacity) return -1;
  capture(L);
  return 0;
}

/* Mirrors contacts.py FallDetector.check: 1 if fallen (pelvis low, torso tilted, a non-sole
 * geom on the floor) */
static int fall_candidate(const Loop* L) {
  const mjData* d = L->d;
  if (d->xpos[3 * L->pelvis_body + 2] < L->fall_pelvis_min) return 1;
  if (d->xmat[9 * L->torso_body + 8] < L->fall_min_cos_tilt) return 1;
  for (int i = 0; i < d->ncon; ++i) {
    int g1 = d->contact[i].geom[0], g2 = d->contact[i].geom[1];
    if (g1 == L->floor_geom || g2 == L->floor_geom) {
      int other = g1 == L->floor_geom ? g2 : g1;
      if (other != L->sole_geom[0] && other != L->sole_geom[1]) return 1;
    }
  }
  return 0;
}

/* Mirrors experiment.py Experiment._estimate_error: the estimate against the true COM at a
 * reference tick before a fall (velocity: MuJoCo's COM velocity, subtree_linvel, which the
 * caller has filled; position: the true COM moved into the pattern's world by the measured
 * ZMP); ticks with no foot loaded left out */
static void estimate_error(Loop* L) {
  const double* out = L->out;
  if (!out[GR_O_ZMP_VALID]) return;
  const mjData* d = L->d;
  const double* com = d->subtree_com + 3 * L->pelvis_body;
  const double* v = d->subtree_linvel + 3 * L->pelvis_body;
  const double* zm = out + GR_O_ZMP_MEASURED_IN_WORLD;
  const double* zs = out + GR_O_ZMP_IN_SIM;
  double position = hypot(out[GR_O_POSITION] - (com[0] + (zm[0] - zs[0])),
                          out[GR_O_POSITION + 1] - (com[1] + (zm[1] - zs[1])));
  double velocity = hypot(out[GR_O_VELOCITY] - v[0], out[GR_O_VELOCITY + 1] - v[1]);
  if (!isfinite(position + velocity)) return;   /* the estimator_nan fault counts those */
  L->estimate_error[0] += position * position;
  if (position > L->estimate_error[1]) L->estimate_error[1] = position;
  L->estimate_error[2] += velocity * velocity;
  if (velocity > L->estimate_error[3]) L->estimate_error[3] = velocity;
  L->estimate_samples += 1;
}

/* What the Python loop may have to do at this reference tick (out's reference_flags): 1 a fall
 * candidate, 2 a COM-error measure at the trigger's threshold or above (gr_set_wake); 0 after a
 * fall (nothing is checked then) */
static int reference_flags(const Loop* L) {
  if (!L->track_max) return 0;
  int flags = fall_candidate(L) ? 1 : 0;
  if (isfinite(L->wake_threshold)) {
    const double* out = L->out;
    double ex = out[GR_O_COM_ERROR], ey = out[GR_O_COM_ERROR + 1];
    double evx = out[GR_O_VELOCITY] - out[GR_O_REFERENCE + GR_ROW_COM_VELOCITY_IN_WORLD];
    double dcm = ex + evx / L->wake_omega;
    double measure = fmax(hypot(ex, ey), hypot(dcm, ey));
    if (!(measure <= L->wake_threshold * (1.0 - 1e-6))) flags |= 2;   /* NaN too */
  }
  return flags;
}

void gr_set_checks(Loop* L, int left_in_contact, int right_in_contact, int track_max,
                   int nan_active) {
  L->in_contact[0] = left_in_contact;
  L->in_contact[1] = right_in_contact;
  L->track_max = track_max;
  L->nan_active = nan_active;
}

/* stats (GR_S_COUNT): laid out as loop_layout.py STATS */
void gr_stats(const Loop* L, double* stats) {
  stats[GR_S_MAX_ERR] = L->max_err;
  stats[GR_S_MAX_TRUE_ERR] = L->max_true_err;
  stats[GR_S_IK_UNREACHABLE_TICKS] = (double)L->ik_unreachable_ticks;
  stats[GR_S_N_HELD] = L->n_held;
  stats[GR_S_PHYSICS_TIME] = L->physics_time;
  for (int i = 0; i < 4; ++i) stats[GR_S_ESTIMATE_ERROR + i] = L->estimate_error[i];
  stats[GR_S_ESTIMATE_SAMPLES] = (double)L->estimate_samples;
  stats[GR_S_PHYSICS_STEPS] = (double)L->physics_steps;
  stats[GR_S_TILT_OFFSET] = L->tilt_offset[0];
  stats[GR_S_TILT_OFFSET + 1] = L->tilt_offset[1];
}

/* MuJoCo's fatal errors inside gr_advance: its default handler would exit the process (the Python
 * bindings catch them around each call; here the run must end as after a Python exception) */
static _Thread_local jmp_buf error_jump;
static _Thread_local int error_guarded;   /* this thread is inside gr_advance */
static char error_message[1024];
static void (*outer_handler)(const char*);  /* mju_user_error before gr_advance set it */

static void on_mujoco_error(const char* message) {
  if (error_guarded) {
    snprintf(error_message, sizeof error_message, "%s", message);
    longjmp(error_jump, 1);
  }
  /* another thread (a viewer's): what would have happened without gr_advance */
  if (outer_handler) outer_handler(message);
  fprintf(stderr, "ERROR: %s\n", message);
  exit(EXIT_FAILURE);
}

const char* gr_error(void) { return error_message; }

/* for tests: a control callback that raises a MuJoCo error inside mj_step (on = 0 removes it) */
static void failing_control(const mjModel* m, mjData* d) {
  (void)m;
  (void)d;
  mju_error("gaitregen test: injected MuJoCo error");
}

void gr_test_failing_control(int on) { mjcb_control = on ? failing_control : NULL; }

/* Run up to ``count`` ticks (SensorGuard, tick, checks); stop before a tick that starts at or
 * after next_push - 1e-9, or after a tick with an event. *ran: ticks run. Returns the events. */
int gr_advance(Loop* L, int count, double next_push, int* ran) {
  mjData* d = L->d;
  const double* out = L->out;
  volatile int n = 0;
  int events = 0;
  void (*previous_handler)(const char*) = mju_user_error;
  if (previous_handler != on_mujoco_error) outer_handler = previous_handler;
  mju_user_error = on_mujoco_error;
  if (setjmp(error_jump)) {
    error_guarded = 0;
    mju_user_error = previous_handler;
    *ran = n;
    return EVENT_FATAL;
  }
  error_guarded = 1;
  while (n < count) {
    if (d->time >= next_push - 1e-9) {
      events |= EVENT_PUSH;
      break;
    }
    if (L->noise_on && (L->tick_index < L->noise_first ||
                        L->tick_index >= L->noise_first + L->noise_count))
      break;   /* no noise row for this tick (compiled.py gives them): return to Python */
    if (guard_sensors(L)) events |= EVENT_HELD;
    tick(L);
    ++n;
    for (int i = 0; i < mjNWARNING; ++i)
      if (d->warning[i].number != L->warning_count[i]) {
        L->warning_count[i] = d->warning[i].number;
        events |= EVENT_WARNING;
      }
    if (events & EVENT_WARNING) break;   /* the Python loop judges this tick before any maxima */
    /* Mirrors experiment.py Experiment._check_estimate: err and true_err, the run's maxima (until a fall) */
    const double* com_true = d->subtree_com + 3 * L->pelvis_body;
    const double* com_ref = out + GR_O_REFERENCE + GR_ROW_COM_IN_WORLD;
    double err = hypot(out[GR_O_COM_ERROR], out[GR_O_COM_ERROR + 1]);
    double true_err = hypot(com_true[0] - com_ref[0], com_true[1] - com_ref[1]);
    if (L->track_max) {
      if (err > L->max_err) L->max_err = err;   /* max(summary, err): NaN leaves it */
      if (true_err > L->max_true_err) L->max_true_err = true_err;
    }
    int finite = isfinite(err + out[GR_O_VELOCITY] + out[GR_O_VELOCITY + 1]);
    if (!finite || L->nan_active) events |= EVENT_ESTIMATE;
    for (int s = 0; s < 2; ++s) {
      double f = out[GR_O_FOOT_FORCE + s];
      if (L->in_contact[s] ? f < L->liftoff_force : f > L->touchdown_force) events |= EVENT_CONTACT;
    }
    if (L->ref_every > 0 && (L->tick_index - 1) % L->ref_every == 0) {   /* experiment.py's
                                                                             reference tick */
      mj_subtreeVel(L->m, d);   /* COM velocities: here and the trace's /com/true */
      if (L->track_max) estimate_error(L);
      int flags = reference_flags(L);
      L->out[GR_O_REFERENCE_FLAGS] = flags;
      if (L->skip_reference && flags) events |= EVENT_REFERENCE;
      else if (L->capture_capacity && !events && n < count) {   /* a tick Python will not see */
        if (L->capture_count < L->capture_capacity) {
          capture(L);   /* then returns if full, or if this frame closes the trace's chunk */
          if (L->capture_count == L->capture_capacity ||
              nearbyint(L->out[GR_O_TIME] * 1e9) >= L->capture_deadline_ns)
            events |= EVENT_CAPTURE;
        } else {   /* full (a caller that did not write them out): the Python loop's tick */
          events |= EVENT_REFERENCE;
        }
      }
    }
    if (events) break;
  }
  error_guarded = 0;
  mju_user_error = previous_handler;
  *ran = n;
  return events ? events : EVENT_COUNT;
}
