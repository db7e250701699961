/* A regenerated pattern's motion in two calls (gaitregen/pattern.py regenerated_motion,
 * feet_and_support): what gaitregen/regeneration.py's Regenerator._pattern builds with numpy and
 * the kernels of _multibody.c and _preview.c one call at a time, the same operations in the same
 * order, so the same floats (tests/test_pattern_kernel.py compares them):
 *
 *   gr_pattern_feet    the ankles (ankle_trajectories) and the support phases
 *                      (support_phases) from the footsteps;
 *   gr_pattern_motion  the COM from the ZMP reference (the preview control of the estimated
 *                      state), the pelvis whose multi-body COM is that COM (stage 2,
 *                      _match_multibody_com) and its multi-body ZMP corrections (stage 3,
 *                      _correct_multibody_zmp, the final motion's COM and ZMP deferred).
 *
 * This file includes _multibody.c and _preview.c (their kernels and inline helpers); SI units
 * (m, s); arrays are C-contiguous doubles, (n, 3) positions row by row. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "_multibody.c"
#undef EXPORT
#include "_preview.c"

/* ---- the feet ----------------------------------------------------------------------------- */

/* numpy's float order for searchsorted: NaN after every number */
static int before(double a, double b) { return a < b || (b != b && a == a); }

/* np.searchsorted(time, value) (side "left"): the first i with time[i] >= value, in numpy's order */
static int search(const double* time, int n, double value) {
  int low = 0, high = n;
  while (low < high) {
    int middle = low + (high - low) / 2;
    if (before(time[middle], value)) low = middle + 1;
    else high = middle;
  }
  return low;
}

/* _quintic: u**3 * (10.0 - 15.0 * u + 6.0 * u**2), numpy's power (libm's pow) and square */
static double quintic(double u) { return pow(u, 3.0) * (10.0 - 15.0 * u + 6.0 * (u * u)); }

/* Ankles (n, 3) [m] of both feet and the support phase (n) of each sample, for m footsteps:
 * foot[k] (0 left, 1 right: the foot that lands), start[k] (lift-off) and touchdown[k] [s],
 * swing[k] (single support) [s], landing (m, 2) [m]. time (n) [s]; start_ankles (2, 3) [m]:
 * left, right at time[0]; swing_phase: the first footstep's phase at time[0] when it lifted
 * off before (a regenerated plan mid-swing); ankle_height, swing_height [m]; codes: support
 * codes double, left, right. Returns 0, or -1 where ankle_trajectories raises (a
 * swing starting after the last sample): nothing meaningful is written then. */
EXPORT int gr_pattern_feet(int n, const double* time, int m, const int* foot, const double* start,
                           const double* touchdown, const double* swing, const double* landing,
                           const double* start_ankles, double swing_phase, double ankle_height,
                           double swing_height, const signed char* codes, double* left,
                           double* right, signed char* support) {
  double* ankles[2] = {left, right};
  for (int side = 0; side < 2; side++)
    for (int i = 0; i < n; i++)
      for (int a = 0; a < 3; a++) ankles[side][3 * i + a] = start_ankles[3 * side + a];
  const double start_time = time[0];
  for (int k = 0; k < m; k++) {
    double* ankle = ankles[foot[k]];
    int first = search(time, n, start[k] - 1e-9), landed = search(time, n, touchdown[k] - 1e-9);
    const double* land = landing + 2 * k;
    double lift_off[2], s0 = 0.0, scale = 1.0;
    int in_air = k == 0 && start[k] < start_time;
    if (in_air) {
      lift_off[0] = start_ankles[3 * foot[k]], lift_off[1] = start_ankles[3 * foot[k] + 1];
      first = 0;
      s0 = quintic(swing_phase);
      scale = 1.0 - s0 > 1e-9 ? 1.0 - s0 : 1e-9;   /* max(1.0 - s0, 1e-9) */
    } else {
      if (first >= n) return -1;   /* ankle[first, :2]: an IndexError in numpy */
      lift_off[0] = ankle[3 * first], lift_off[1] = ankle[3 * first + 1];
    }
    double move[2] = {land[0] - lift_off[0], land[1] - lift_off[1]};
    for (int i = first; i < landed; i++) {
      double phase, blend;
      if (in_air) {
        phase = swing_phase + (1.0 - swing_phase) * (time[i] - start_time) / (touchdown[k] - start_time);
        blend = (quintic(phase) - s0) / scale;
      } else {
        phase = (time[i] - start[k]) / swing[k];
        blend = quintic(phase);
      }
      ankle[3 * i] = lift_off[0] + blend * move[0];
      ankle[3 * i + 1] = lift_off[1] + blend * move[1];
      ankle[3 * i + 2] = ankle_height + swing_height * 64.0 * pow(phase * (1.0 - phase), 3.0);
    }
    for (int i = landed; i < n; i++) {
      ankle[3 * i] = land[0], ankle[3 * i + 1] = land[1], ankle[3 * i + 2] = ankle_height;
    }
  }
  for (int i = 0; i < n; i++) support[i] = codes[0];
  for (int k = 0; k < m; k++) {   /* single support from lift-off to touchdown, foot k's stance */
    double from = start[k] - 1e-9, to = touchdown[k] - 1e-9;
    for (int i = 0; i < n; i++)
      if (time[i] >= from && time[i] < to) support[i] = codes[foot[k] == 0 ? 2 : 1];
  }
  return 0;
}

/* ---- the motion --------------------------------------------------------------------------- */

static int all_finite(const double* x, int count) {
  for (int i = 0; i < count; i++)
    if (!isfinite(x[i])) return 0;
  return 1;
}

/* the preview control of two axes: reference (n, 2) [m], initial (2, 3) [c, c', c''], states
 * (2, 3, n) as gr_preview_track's; padded (n + steps) and sums (2 n) scratch */
static void track2(int n, const double* reference, int steps, const double* gains,
                   const double* params, const double* initial, double* padded, double* sums,
                   double* states) {
  double* ff[2] = {sums, sums + n};
  for (int i = 0; i < 2; ++i) feedforward_of(n, reference + i, 2, steps, gains, padded, ff[i]);
  run(2, n, reference, ff, 2, params, initial, states);
}

enum {
  MOTION_OK = 0, MOTION_NO_MEMORY = -1, MOTION_REFERENCE = -2, MOTION_SENSITIVITY = -3,
  MOTION_ERROR = -4
};

/* The regenerated pattern's COM (n, 3) [m], COM velocity (n, 3) [m/s] and pelvis (n, 3) [m]
 * from its ZMP reference (n, 2) [m] and ankles (n, 3) [m], samples dt [s] apart:
 *   the preview control from initial (2, 3) (x, y: position [m], velocity [m/s], acceleration
 *   [m/s^2]); com z = com_height [m], its velocity's z 0;
 *   stage 2: pelvis = COM + pelvis_offset (2) [m] at pelvis_height [m], the sensitivity d com /
 *   d pelvis from a probe [m] shift, the chord iteration to tolerance [m] in max_iterations;
 *   stage 3: passes (>= 1) times the multi-body ZMP (weight m g [N]) error tracked from rest,
 *   divided by the sensitivity, added to the pelvis.
 * The multi-body model as _multibody.c's (axes, constants, ik); the preview as _preview.c's
 * (steps, gains, params). report (4): sensitivity (2), 1.0 if stage 2 reached the tolerance
 * else 0.0, and when it did not its largest COM error left [m] (NaN if a COM was not finite;
 * NaN when it did). Returns MOTION_OK, or:
 * MOTION_NO_MEMORY, MOTION_REFERENCE (the ZMP reference is not finite), MOTION_SENSITIVITY
 * (a sensitivity not above 0.05, reported), MOTION_ERROR (a multi-body ZMP error not finite). */
EXPORT int gr_pattern_motion(int n, double dt, const int* axes, const double* constants,
                             const double* ik, double weight, int steps, const double* gains,
                             const double* params, const double* zmp_reference,
                             const double* initial, const double* pelvis_offset,
                             double pelvis_height, double com_height, const double* left,
                             const double* right, double probe, double tolerance,
                             int max_iterations, int passes, double* com, double* com_velocity,
                             double* pelvis, double* report) {
  report[0] = report[1] = report[2] = 0.0;
  report[3] = NAN;
  if (!all_finite(zmp_reference, 2 * n)) return MOTION_REFERENCE;
  size_t size = (size_t)n;
  double* memory = malloc(sizeof(double) * (size + steps + 51 * size));
  if (!memory) return MOTION_NO_MEMORY;
  double* padded = memory;                   /* the preview's (n + steps) */
  double* sums = padded + size + steps;      /* its feedforward (2, n) */
  double* states = sums + 2 * size;          /* its output (2, 3, n) */
  double* body = states + 6 * size;          /* the multi-body COM (n, 3) */
  double* shifted = body + 3 * size;         /* the probe's pelvis (n, 3) */
  double* shifted_com = shifted + 3 * size;  /* and its COM (n, 3) */
  double* target = shifted_com + 3 * size;   /* the COM (n, 2) stage 2 matches, then ZMP errors */
  double* joints = target + 2 * size;        /* cosines, sines (2, 6, 2, n) */
  double* momentum = joints + 24 * size;     /* (n, 6) */
  double* zmp = momentum + 6 * size;         /* (n, 2) */
  /* the COM from the estimated state */
  track2(n, zmp_reference, steps, gains, params, initial, padded, sums, states);
  for (int i = 0; i < n; i++)
    for (int a = 0; a < 2; a++) {
      double position = states[3 * n * a + i];
      target[2 * i + a] = position;
      com[3 * i + a] = position;
      com_velocity[3 * i + a] = states[3 * n * a + n + i];
      pelvis[3 * i + a] = position + pelvis_offset[a];
    }
  for (int i = 0; i < n; i++) {
    com[3 * i + 2] = com_height;
    com_velocity[3 * i + 2] = 0.0;
    pelvis[3 * i + 2] = pelvis_height;
  }
  /* stage 2: the sensitivity, then the chord iteration */
  gr_mb_com_ik(n, axes, constants, ik, pelvis, left, right, body);
  for (int i = 0; i < n; i++) {
    shifted[3 * i] = pelvis[3 * i] + probe;
    shifted[3 * i + 1] = pelvis[3 * i + 1] + probe;
    shifted[3 * i + 2] = pelvis[3 * i + 2];
  }
  gr_mb_com_ik(n, axes, constants, ik, shifted, left, right, shifted_com);
  double sensitivity[2];
  for (int a = 0; a < 2; a++) {   /* np.mean(axis=0): the samples summed in order, over n */
    double sum = 0.0;
    for (int i = 0; i < n; i++) sum += shifted_com[3 * i + a] - body[3 * i + a];
    sensitivity[a] = sum / (double)n / probe;
    report[a] = sensitivity[a];
  }
  if (!(sensitivity[0] > 0.05 && sensitivity[1] > 0.05)) {
    free(memory);
    return MOTION_SENSITIVITY;
  }
  int converged = gr_mb_match_com(n, axes, constants, ik, target, sensitivity, tolerance,
                                  max_iterations, pelvis, left, right, body);
  report[2] = converged ? 1.0 : 0.0;
  if (!converged) {   /* the largest COM error left, for the caller's warning */
    double worst = 0.0;
    for (int i = 0; i < 2 * n; i++) {
      double e = fabs(target[i] - body[3 * (i / 2) + i % 2]);
      if (e != e) {
        worst = NAN;
        break;
      }
      worst = e > worst ? e : worst;
    }
    report[3] = worst;
  }
  /* stage 3: the multi-body ZMP's error tracked from rest, passes times */
  double rest[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
  for (int pass = 0; pass < passes; pass++) {
    gr_mb_momentum_ik(n, dt, axes, constants, ik, pelvis, left, right, joints, joints + 12 * size,
                      body, momentum);
    gr_mb_zmp(n, dt, weight, body, momentum, zmp);
    for (int i = 0; i < 2 * n; i++) target[i] = zmp_reference[i] - zmp[i];
    if (!all_finite(target, 2 * n)) {
      free(memory);
      return MOTION_ERROR;
    }
    track2(n, target, steps, gains, params, rest, padded, sums, states);
    for (int i = 0; i < n; i++)
      for (int a = 0; a < 2; a++) pelvis[3 * i + a] += states[3 * n * a + i] / sensitivity[a];
  }
  free(memory);
  return MOTION_OK;
}
