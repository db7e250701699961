/* Batched box-constrained least squares of a few variables, by enumerating the faces of the box:
 * min ||M z + c||^2 over lo <= z <= hi, for N independent rows (gaitregen/boxlsq.py; the
 * always-feasible regeneration, gaitregen/methods/kryczka2015_sole.py).
 *
 * Mirrored in gaitregen/boxlsq.py: box_least_squares_numpy(), the same algorithm (faces in the
 * order of itertools.product((0, 1, 2), repeat=n): 0 free, 1 at the lower bound, 2 at the upper;
 * each face's free variables by modified Gram-Schmidt QR (computed once a row per set of free
 * variables) and back substitution; a face counts
 * if its minimiser lies in the box within 1e-12; the first face of least cost wins; a variable
 * whose bounds are equal is held at them, the faces with it free or at its upper bound, which
 * repeat its lower one or leave the box, not tried; and when the first face tried, every other
 * variable free, has its minimiser in the box no other face is: it is the convex problem's).
 * The right-hand side is swept with the columns (Bjorck's modified Gram-Schmidt for least
 * squares), which keeps each face's minimiser accurate at the condition numbers of ~1e9 that
 * the limit cycle's weight gives the lateral rows.
 *
 * Layout (row-major, C-contiguous doubles): M (N, m, n), c (N, m), lo and hi (N, n); out z
 * (N, n) and cost (N,) (+inf where no face lies in the box, e.g. non-finite input).
 * Limits: n <= GR_BOX_MAX_N, m <= GR_BOX_MAX_M. Returns 0, or -1 for sizes beyond them.
 */
#include <math.h>

#define GR_BOX_MAX_N 4
#define GR_BOX_MAX_M 16

/* One row's problem: M (m, n), c (m), lo and hi (n); out z (n) and *cost. faces = 3^n. */
static void box_row(int m, int n, int faces, const double *Mr, const double *cr,
                    const double *l, const double *h, double *z_out, double *cost_out)
{
    double best = INFINITY, best_z[GR_BOX_MAX_N] = {0.0};
    double Qs[1 << GR_BOX_MAX_N][GR_BOX_MAX_N][GR_BOX_MAX_M];
    double Rs[1 << GR_BOX_MAX_N][GR_BOX_MAX_N][GR_BOX_MAX_N];
    int have[1 << GR_BOX_MAX_N] = {0}, first = 1;
    for (int f = 0; f < faces; f++) {
        /* the face's digits, most significant first (itertools.product's order) */
        int face[GR_BOX_MAX_N], free_[GR_BOX_MAX_N], nfree = 0, pinned = 0;
        for (int i = n - 1, rest = f; i >= 0; i--, rest /= 3)
            face[i] = rest % 3;
        for (int i = 0; i < n; i++)
            if (l[i] == h[i] && face[i] != 1)
                pinned = 1;   /* a variable with lo == hi: only its lower face counts */
        if (pinned)
            continue;
        double z[GR_BOX_MAX_N];
        for (int i = 0; i < n; i++) {
            z[i] = face[i] == 1 ? l[i] : face[i] == 2 ? h[i] : 0.0;
            if (face[i] == 0)
                free_[nfree++] = i;
        }
        int inside = 1;
        if (nfree > 0) {
            double r[GR_BOX_MAX_M];
            for (int k = 0; k < m; k++) {
                double s = 0.0;
                for (int i = 0; i < n; i++)
                    if (face[i] != 0)
                        s += Mr[k * n + i] * z[i];
                r[k] = cr[k] + s;
            }
            /* the QR of the free columns: once a row per set of free variables */
            int mask = 0;
            for (int j = 0; j < nfree; j++)
                mask |= 1 << free_[j];
            double (*Q)[GR_BOX_MAX_M] = Qs[mask];
            double (*R)[GR_BOX_MAX_N] = Rs[mask];
            if (!have[mask]) {
                have[mask] = 1;
                for (int j = 0; j < nfree; j++)
                    for (int k = 0; k < m; k++)
                        Q[j][k] = Mr[k * n + free_[j]];
                for (int j = 0; j < nfree; j++) {
                    for (int i = 0; i < j; i++) {
                        double s = 0.0;
                        for (int k = 0; k < m; k++)
                            s += Q[i][k] * Q[j][k];
                        R[i][j] = s;
                        for (int k = 0; k < m; k++)
                            Q[j][k] -= s * Q[i][k];
                    }
                    double s = 0.0;
                    for (int k = 0; k < m; k++)
                        s += Q[j][k] * Q[j][k];
                    R[j][j] = sqrt(s);
                    for (int k = 0; k < m; k++)
                        Q[j][k] /= R[j][j];
                }
            }
            /* Q^T r by the same sweep that made Q (Bjorck's modified Gram-Schmidt for least
             * squares): r is orthogonalised column after column, not projected on the final
             * Q at once, whose error grows with the condition number squared (~1e9 on the
             * lateral rows, the limit cycle's weight beside the footsteps') */
            double b[GR_BOX_MAX_N], zf[GR_BOX_MAX_N];
            for (int j = 0; j < nfree; j++) {
                double s = 0.0;
                for (int k = 0; k < m; k++)
                    s += Q[j][k] * r[k];
                b[j] = -s;
                for (int k = 0; k < m; k++)
                    r[k] -= s * Q[j][k];
            }
            for (int j = nfree - 1; j >= 0; j--) {
                double s = 0.0;
                for (int i = j + 1; i < nfree; i++)
                    s += R[j][i] * zf[i];
                zf[j] = (b[j] - s) / R[j][j];
            }
            for (int j = 0; j < nfree; j++)
                z[free_[j]] = zf[j];
            for (int i = 0; i < n; i++)
                if (!(z[i] >= l[i] - 1e-12 && z[i] <= h[i] + 1e-12))
                    inside = 0;
        }
        if (!inside) {
            first = 0;
            continue;
        }
        double cost = 0.0;
        for (int k = 0; k < m; k++) {
            double s = 0.0;
            for (int i = 0; i < n; i++)
                s += Mr[k * n + i] * z[i];
            s += cr[k];
            cost += s * s;
        }
        if (cost < best) {
            best = cost;
            for (int i = 0; i < n; i++)
                best_z[i] = z[i];
        }
        if (first)
            break;   /* the first face tried, every unpinned variable free, has its
                      * minimiser in the box: the minimum (the cost is convex) */
    }
    for (int i = 0; i < n; i++)
        z_out[i] = best_z[i];
    *cost_out = best;
}

static int box_faces(int n)
{
    int faces = 1;
    for (int i = 0; i < n; i++)
        faces *= 3;
    return faces;
}

int gr_box_lsq(int N, int m, int n, const double *M, const double *c, const double *lo,
               const double *hi, double *z_out, double *cost_out)
{
    if (n < 1 || n > GR_BOX_MAX_N || m < 1 || m > GR_BOX_MAX_M || N < 0)
        return -1;
    const int faces = box_faces(n);
    for (int row = 0; row < N; row++)
        box_row(m, n, faces, M + (long)row * m * n, c + (long)row * m, lo + (long)row * n,
                hi + (long)row * n, z_out + (long)row * n, cost_out + row);
    return 0;
}

/* The residual rows of kryczka2015_sole's relaxed problem for N rows of step times
 * (gaitregen/methods/kryczka2015_sole.py Kryczka2015Sole._evaluate, whose numpy arithmetic this
 * mirrors operation for operation, so the same floats): the LIP's cosh, k sinh, sinh / k of
 * each time, A, B, C (N, 3), and the scalars p (see SOLE_* below). Out: rows (N, 5, 4), the
 * lateral residuals' coefficients of (p_y, f1, d2, 1); diff (N, 4), y3w - y1w (the limit
 * cycle's miss); with sagittal, srows (N, 3, 3), the sagittal ones' of (p_x, x_SL, 1). */
enum { SOLE_S, SOLE_Y0, SOLE_YD0, SOLE_ROOT, SOLE_ROOT_K, SOLE_DY3, SOLE_YD3_REF, SOLE_W0,
       SOLE_Y1_REF, SOLE_W1, SOLE_Y2_REF, SOLE_COP, SOLE_X0, SOLE_XD0, SOLE_W2, SOLE_SL_REF,
       SOLE_W5, SOLE_XD2_REF, SOLE_COUNT };

/* One row of gr_sole_rows: A, B, C (3) of its times; r (5, 4), dd (4), s (3, 3) if sagittal. */
static void sole_row(const double *A, const double *B, const double *C, const double *p,
                     int sagittal, double *r, double *dd, double *s)
{
    static const double F1[4] = {0.0, 1.0, 0.0, 0.0}, F2[4] = {0.0, 1.0, 1.0, 0.0};
    static const double K[4] = {0.0, 0.0, 0.0, 1.0}, P[4] = {1.0, 0.0, 0.0, 0.0};
    static const double E[3] = {0.0, 1.0, 0.0};
    const double A0 = A[0], A1 = A[1], A2 = A[2];
    const double B0 = B[0], B1 = B[1], B2 = B[2];
    const double C0 = C[0], C1 = C[1], C2 = C[2];
    double y1w[4] = {1.0 - A0, 0.0, 0.0, p[SOLE_S] + p[SOLE_Y0] * A0 + p[SOLE_YD0] * B0};
    double yd1[4] = {-C0, 0.0, 0.0, p[SOLE_Y0] * C0 + p[SOLE_YD0] * A0};
    for (int j = 0; j < 4; j++) {
        double u1 = y1w[j] - F1[j];
        double y2w = F1[j] + u1 * A1 + yd1[j] * B1;
        double yd2 = u1 * C1 + yd1[j] * A1;
        double u2 = y2w - F2[j];
        double y3w = F2[j] + u2 * A2 + yd2 * B2;
        double yd3 = u2 * C2 + yd2 * A2;
        dd[j] = y3w - y1w[j];
        r[j] = p[SOLE_ROOT] * (y3w - y1w[j] - p[SOLE_DY3] * K[j]);
        r[4 + j] = p[SOLE_ROOT_K] * (yd3 - p[SOLE_YD3_REF] * K[j]);
        r[8 + j] = p[SOLE_W0] * (u1 - p[SOLE_Y1_REF] * K[j]);
        r[12 + j] = p[SOLE_W1] * (u2 - p[SOLE_Y2_REF] * K[j]);
        r[16 + j] = p[SOLE_COP] * P[j];
    }
    if (!sagittal)
        return;
    double x_end0[3] = {1.0 - A0, 0.0, p[SOLE_X0] * A0 + p[SOLE_XD0] * B0};
    double xd1[3] = {-C0, 0.0, p[SOLE_X0] * C0 + p[SOLE_XD0] * A0};
    const double SL[3] = {0.0, 0.0, p[SOLE_SL_REF]}, XD[3] = {0.0, 0.0, p[SOLE_XD2_REF]};
    for (int j = 0; j < 3; j++) {
        double xd2 = (x_end0[j] - E[j]) * C1 + xd1[j] * A1;
        s[j] = p[SOLE_W2] * (E[j] - SL[j]);
        s[3 + j] = p[SOLE_W5] * (xd2 - XD[j]);
        s[6 + j] = p[SOLE_COP] * P[j];
    }
}

int gr_sole_rows(int N, const double *A, const double *B, const double *C, const double *p,
                 int sagittal, double *rows, double *diff, double *srows)
{
    if (N < 0)
        return -1;
    for (int n = 0; n < N; n++)
        sole_row(A + 3L * n, B + 3L * n, C + 3L * n, p, sagittal, rows + 20L * n, diff + 4L * n,
                 sagittal ? srows + 9L * n : 0);
    return 0;
}

/* numpy's maximum and minimum: NaN if either is NaN (fmax and fmin drop it); of two equal
 * numbers (+0 and -0) the second, as numpy's loops give it (numpy does not promise this) */
static double np_maximum(double a, double b) { return (a > b || a != a) ? a : b; }
static double np_minimum(double a, double b) { return (a < b || a != a) ? a : b; }

/* Kryczka2015Sole._evaluate for N rows of step times T (N, 3) (gaitregen/methods/
 * kryczka2015_sole.py, whose numpy arithmetic this mirrors operation for operation, so the same
 * floats): the rows of gr_sole_rows from A, B, C (N, 3) and p (SOLE_*), each row's box (the
 * scalars q, EVAL_* below: the CoP's and the footsteps' bounds, with limit the present swing's
 * landing limit per row, landing_move_limit), the lateral box problem, the limit cycle's miss,
 * with sagittal the sagittal box problem, the timing terms. Out: cost (N), extra (6, N): p_y,
 * f1, f2, p_x, x_SL and the miss per row, and with limit lands (N): 1 where the row leaves the
 * swing the time to land (swing_can_land), else 0. */
enum { EVAL_P_LO, EVAL_P_HI, EVAL_F1_LO, EVAL_F1_HI, EVAL_D2_LO, EVAL_D2_HI, EVAL_PLANNED,
       EVAL_INSIDE, EVAL_ACCEL, EVAL_PEAK, EVAL_TIME, EVAL_HALF_DS, EVAL_EARLIEST, EVAL_LIFT,
       EVAL_MIN_SWING, EVAL_LAND_NEED, EVAL_H_X, EVAL_LENGTH_LO, EVAL_LENGTH_HI, EVAL_W3,
       EVAL_W4, EVAL_T_REF, EVAL_COUNT };

int gr_sole_evaluate(int N, const double *T, const double *A, const double *B, const double *C,
                     const double *p, const double *q, int sagittal, int limit, double *cost,
                     double *extra, unsigned char *lands)
{
    if (N < 0)
        return -1;
    for (int n = 0; n < N; n++) {
        double r[20], dd[4], s[9];
        sole_row(A + 3L * n, B + 3L * n, C + 3L * n, p, sagittal, r, dd, s);
        const double *t = T + 3L * n;
        double lo[3] = {q[EVAL_P_LO], q[EVAL_F1_LO], q[EVAL_D2_LO]};
        double hi[3] = {q[EVAL_P_HI], q[EVAL_F1_HI], q[EVAL_D2_HI]};
        if (limit) {
            /* swing_time_left, landing_move_limit, swing_can_land */
            const double touchdown = q[EVAL_TIME] + t[0] - q[EVAL_HALF_DS];
            const double start = np_maximum(q[EVAL_EARLIEST],
                                            np_minimum(q[EVAL_LIFT], touchdown - q[EVAL_MIN_SWING]));
            const double left = np_maximum(touchdown - start, 0.0);
            const double room = q[EVAL_ACCEL] * (left * left);
            const double reach = room / q[EVAL_PEAK];
            const double f1_lo = np_maximum(q[EVAL_F1_LO], q[EVAL_PLANNED] - reach);
            const double f1_hi = np_minimum(q[EVAL_F1_HI], q[EVAL_PLANNED] + reach);
            const int empty = f1_lo > f1_hi;
            lo[1] = empty ? q[EVAL_INSIDE] : f1_lo;
            hi[1] = empty ? q[EVAL_INSIDE] : f1_hi;
            lands[n] = room >= q[EVAL_LAND_NEED];
        }
        double M[15], c[5], z[3], lateral;
        for (int k = 0; k < 5; k++) {
            M[3 * k] = r[4 * k];
            M[3 * k + 1] = r[4 * k + 1];
            M[3 * k + 2] = r[4 * k + 2];
            c[k] = r[4 * k + 3];
        }
        box_row(5, 3, 27, M, c, lo, hi, z, &lateral);
        const double miss = fabs(dd[0] * z[0] + dd[1] * z[1] + dd[2] * z[2] + dd[3]
                                 - p[SOLE_DY3]);
        double along = 0.0, p_x = 0.0, length = 0.0 + p[SOLE_SL_REF];
        if (sagittal) {
            double Ms[6], cs[3], zs[2];
            const double slo[2] = {-q[EVAL_H_X], q[EVAL_LENGTH_LO]};
            const double shi[2] = {q[EVAL_H_X], q[EVAL_LENGTH_HI]};
            for (int k = 0; k < 3; k++) {
                Ms[2 * k] = s[3 * k];
                Ms[2 * k + 1] = s[3 * k + 1];
                cs[k] = s[3 * k + 2];
            }
            box_row(3, 2, 9, Ms, cs, slo, shi, zs, &along);
            p_x = zs[0];
            length = zs[1];
        }
        const double d1 = t[1] - q[EVAL_T_REF], d2 = t[2] - q[EVAL_T_REF];
        const double timing = q[EVAL_W3] * (d1 * d1) + q[EVAL_W4] * (d2 * d2);
        cost[n] = lateral + along + timing;
        extra[n] = z[0];
        extra[N + n] = z[1];
        extra[2L * N + n] = z[1] + z[2];
        extra[3L * N + n] = p_x;
        extra[4L * N + n] = length;
        extra[5L * N + n] = miss;
    }
    return 0;
}
