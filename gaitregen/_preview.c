/* The preview controller's closed-loop recursion of one axis (gaitregen/preview.py
 * PreviewController._run_axis), compiled: the same operations in the same order, so the same
 * floats as the plain-float reference. Loaded by preview.py; SI units (m, s). */

/* params: dt [s], dt^2/2, dt^3/6, zmp lever z/g [s^2], G_I, G_x (3) */
void gr_preview_run(int n, const double* reference, const double* feedforward, int stride,
                    const double* params, const double* initial, double* out) {
  const double dt = params[0], half_dt2 = params[1], sixth_dt3 = params[2], lever = params[3];
  const double g_i = params[4], g_c = params[5], g_v = params[6], g_a = params[7];
  double c = initial[0], v = initial[1], a = initial[2], error_sum = 0.0;
  for (int k = 0; k < n; ++k) {
    out[k] = c;
    out[n + k] = v;
    out[2 * n + k] = a;
    error_sum += c - lever * a - reference[k * stride];
    double jerk = -g_i * error_sum - g_c * c - g_v * v - g_a * a - feedforward[k * stride];
    double c_next = c + dt * v + half_dt2 * a + sixth_dt3 * jerk;
    double v_next = v + dt * a + half_dt2 * jerk;
    a = a + dt * jerk;
    c = c_next;
    v = v_next;
  }
}
