/* The preview controller's tracking of a whole ZMP reference (gaitregen/preview.py
 * PreviewController.track), compiled: the preview feedforward and the closed-loop recursion of
 * each axis, the same operations in the same order as the plain-float reference
 * (PreviewController._feedforward and _run_axis), so the same floats. Loaded by preview.py; SI
 * units (m, s). */
#include <stdlib.h>

/* one build per instruction set, chosen at load time (an ifunc: GCC on x86-64 with glibc) */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__GLIBC__)
#define EXPORT __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define EXPORT
#endif

/* The closed-loop recursion of `together` (1 or 2) axes at once (their dependency chains
 * interleave; each axis's floats are those of running it alone): axis i's
 * reference[k * stride + i] [m] and feedforward[i][k] for k < n, initial + 3 i = [c, c', c''],
 * out + 3 n i = rows c [m], c' [m/s], c'' [m/s^2]. params: dt [s], dt^2/2, dt^3/6, zmp lever
 * z/g [s^2], G_I, G_x (3). Inlined with a constant `together`, so the axis loop unrolls. */
static inline __attribute__((always_inline)) void run(
    int together, int n, const double* reference, double* const* feedforward, int stride,
    const double* params, const double* initial, double* out) {
  const double dt = params[0], half_dt2 = params[1], sixth_dt3 = params[2], lever = params[3];
  const double g_i = params[4], g_c = params[5], g_v = params[6], g_a = params[7];
  double c[2], v[2], a[2], error_sum[2];
  for (int i = 0; i < together; ++i)
    c[i] = initial[3 * i], v[i] = initial[3 * i + 1], a[i] = initial[3 * i + 2], error_sum[i] = 0.0;
  for (int k = 0; k < n; ++k)
    for (int i = 0; i < together; ++i) {
      double* o = out + 3 * n * i;
      o[k] = c[i];
      o[n + k] = v[i];
      o[2 * n + k] = a[i];
      error_sum[i] += c[i] - lever * a[i] - reference[k * stride + i];
      double jerk = -g_i * error_sum[i] - g_c * c[i] - g_v * v[i] - g_a * a[i] - feedforward[i][k];
      double c_next = c[i] + dt * v[i] + half_dt2 * a[i] + sixth_dt3 * jerk;
      double v_next = v[i] + dt * a[i] + half_dt2 * jerk;
      a[i] = a[i] + dt * jerk;
      c[i] = c_next;
      v[i] = v_next;
    }
}

/* feedforward[k] = sum_{j < steps} gains[j] p[k + 1 + j] for k < n, each sum from 0 in the
 * order of j, with p the reference of one axis (reference[i * stride], i < n) continued by its
 * last value. Every lane k adds its own terms in that order: vectorised over k, the floats of
 * the scalar loop. */
static inline __attribute__((always_inline)) void feedforward_of(
    int n, const double* reference, int stride, int steps, const double* restrict gains,
    double* restrict padded, double* restrict out) {
  for (int i = 0; i < n + steps; ++i) padded[i] = reference[(i < n ? i : n - 1) * stride];
  for (int k = 0; k < n; ++k) out[k] = 0.0;
  for (int j = 0; j < steps; ++j) {   /* term j of every sum */
    const double g = gains[j];
    const double* restrict p = padded + 1 + j;
    for (int k = 0; k < n; ++k) out[k] += g * p[k];
  }
}

/* track for `axes` axes: reference (n, axes) row-major [m], the preview gains (steps), params
 * as run's, initial (axes, 3), out (axes, 3, n). Returns 0, or -1 when out of memory
 * (nothing written). */
EXPORT int gr_preview_track(int n, int axes, const double* reference, int steps,
                            const double* gains, const double* params, const double* initial,
                            double* out) {
  double* padded = malloc(sizeof(double) * (size_t)(n + steps));
  double* sums = malloc(sizeof(double) * (size_t)(2 * n));
  if (!padded || !sums) {
    free(padded);
    free(sums);
    return -1;
  }
  double* ff[2] = {sums, sums + n};
  for (int axis = 0; axis < axes; axis += 2) {
    int pair = axes - axis >= 2;
    for (int i = 0; i < 1 + pair; ++i)
      feedforward_of(n, reference + axis + i, axes, steps, gains, padded, ff[i]);
    if (pair)
      run(2, n, reference + axis, ff, axes, params, initial + 3 * axis, out + 3 * n * axis);
    else
      run(1, n, reference + axis, ff, axes, params, initial + 3 * axis, out + 3 * n * axis);
  }
  free(padded);
  free(sums);
  return 0;
}
