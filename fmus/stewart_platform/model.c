/* model.c -- Stewart platform: leg servos with stroke/velocity/acceleration limits, forward
 * kinematics (Newton-Raphson) to the pose, and the motion at the driver's head.
 *
 * Frames (readme.md): I = base frame (x forward, y right, z down, origin at the base joint plane
 * centre); S = platform frame (origin at the platform joint plane centre, at (0, 0, -h0) in I at
 * neutral); pose = (x, y, z) displacement of S from neutral in I axes and Euler angles (phi,
 * theta, psi) with L = Rx(phi) Ry(theta) Rz(psi) mapping I into S; D = driver frame, parallel to
 * S at (0, 0, -head_height_m) in S. Same equations as hil/kinematics.py.
 */
#include <math.h>
#include <string.h>

#include "model.h"

#define PI 3.14159265358979323846

/* ---- variable access by leg index ------------------------------------------------------- */

static double *setpoint(Variables *v, int i)
{
    double *p[6] = {&v->leg1_len_setpoint_m, &v->leg2_len_setpoint_m, &v->leg3_len_setpoint_m,
                    &v->leg4_len_setpoint_m, &v->leg5_len_setpoint_m, &v->leg6_len_setpoint_m};
    return p[i];
}

static const char *setpoint_name(int i)
{
    static const char *n[6] = {"leg1_len_setpoint_m", "leg2_len_setpoint_m", "leg3_len_setpoint_m",
                               "leg4_len_setpoint_m", "leg5_len_setpoint_m", "leg6_len_setpoint_m"};
    return n[i];
}

static void base_angles(const Variables *v, double a[6])
{
    a[0] = v->base_joint_angle_1_rad; a[1] = v->base_joint_angle_2_rad;
    a[2] = v->base_joint_angle_3_rad; a[3] = v->base_joint_angle_4_rad;
    a[4] = v->base_joint_angle_5_rad; a[5] = v->base_joint_angle_6_rad;
}

static void platform_angles(const Variables *v, double a[6])
{
    a[0] = v->platform_joint_angle_1_rad; a[1] = v->platform_joint_angle_2_rad;
    a[2] = v->platform_joint_angle_3_rad; a[3] = v->platform_joint_angle_4_rad;
    a[4] = v->platform_joint_angle_5_rad; a[5] = v->platform_joint_angle_6_rad;
}

/* ---- small linear algebra ----------------------------------------------------------------- */

static void cross(const double a[3], const double b[3], double c[3])
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

static double dot(const double a[3], const double b[3])
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* y = M x (3x3) and y = M^T x */
static void mul(const double M[3][3], const double x[3], double y[3])
{
    for (int r = 0; r < 3; ++r) y[r] = M[r][0] * x[0] + M[r][1] * x[1] + M[r][2] * x[2];
}

static void mul_t(const double M[3][3], const double x[3], double y[3])
{
    for (int r = 0; r < 3; ++r) y[r] = M[0][r] * x[0] + M[1][r] * x[1] + M[2][r] * x[2];
}

/* Solve A x = b (6x6) by Gaussian elimination with partial pivoting; false if singular. */
static bool solve6(const double A_in[6][6], const double b_in[6], double x[6])
{
    double A[6][6], b[6];
    memcpy(A, A_in, sizeof A);
    memcpy(b, b_in, sizeof b);
    for (int k = 0; k < 6; ++k) {
        int p = k;
        for (int r = k + 1; r < 6; ++r) if (fabs(A[r][k]) > fabs(A[p][k])) p = r;
        if (!(fabs(A[p][k]) > 1e-9)) return false;
        if (p != k) {
            for (int c = 0; c < 6; ++c) { double t = A[k][c]; A[k][c] = A[p][c]; A[p][c] = t; }
            { double t = b[k]; b[k] = b[p]; b[p] = t; }
        }
        for (int r = k + 1; r < 6; ++r) {
            double f = A[r][k] / A[k][k];
            for (int c = k; c < 6; ++c) A[r][c] -= f * A[k][c];
            b[r] -= f * b[k];
        }
    }
    for (int k = 5; k >= 0; --k) {
        double s = b[k];
        for (int c = k + 1; c < 6; ++c) s -= A[k][c] * x[c];
        x[k] = s / A[k][k];
    }
    return true;
}

/* ---- kinematics (hil/kinematics.py) ------------------------------------------------------- */

/* L = Rx(phi) Ry(theta) Rz(psi): I -> S (thesis eq. 2.18). R = L^T maps S into I. */
static void rot_L(double phi, double th, double psi, double L[3][3])
{
    double cf = cos(phi), sf = sin(phi), ct = cos(th), st = sin(th), cp = cos(psi), sp = sin(psi);
    L[0][0] = ct * cp;                L[0][1] = ct * sp;                L[0][2] = -st;
    L[1][0] = sf * st * cp - cf * sp; L[1][1] = sf * st * sp + cf * cp; L[1][2] = sf * ct;
    L[2][0] = cf * st * cp + sf * sp; L[2][1] = cf * st * sp - sf * cp; L[2][2] = cf * ct;
}

/* omega_S = E(phi, theta) * euler_rates (thesis eq. 2.20-2.22) */
static void euler_E(double phi, double th, double E[3][3])
{
    double cf = cos(phi), sf = sin(phi), ct = cos(th), st = sin(th);
    E[0][0] = 1.0; E[0][1] = 0.0; E[0][2] = -st;
    E[1][0] = 0.0; E[1][1] = cf;  E[1][2] = sf * ct;
    E[2][0] = 0.0; E[2][1] = -sf; E[2][2] = cf * ct;
}

/* dE/dt * euler_rates: the part of the body angular acceleration not proportional to eta'' */
static void euler_Edot_rate(const double pose[6], const double rate[6], double out[3])
{
    double cf = cos(pose[3]), sf = sin(pose[3]), ct = cos(pose[4]), st = sin(pose[4]);
    double df = rate[3], dt = rate[4], dp = rate[5];
    out[0] = -ct * dt * dp;
    out[1] = -sf * df * dt + (cf * ct * df - sf * st * dt) * dp;
    out[2] = -cf * df * dt - (sf * ct * df + cf * st * dt) * dp;
}

/* Leg vectors v_i = o + R p_i - b_i in I, lengths, and L (I -> S). */
static void legs_at(const ModelInstance *comp, const double pose[6], double v[6][3], double len[6],
                    double L[3][3])
{
    const Internal *x = &comp->d.x;
    double o[3] = {pose[0], pose[1], pose[2] - comp->d.v.neutral_height_m};
    rot_L(pose[3], pose[4], pose[5], L);
    for (int i = 0; i < 6; ++i) {
        double Rp[3];
        mul_t(L, x->plat_m[i], Rp);
        for (int k = 0; k < 3; ++k) v[i][k] = o[k] + Rp[k] - x->base_m[i][k];
        len[i] = sqrt(dot(v[i], v[i]));
    }
}

/* J = d legs / d pose: row i = [u_i, (p_i x L u_i)^T E]. */
static void jacobian(const ModelInstance *comp, const double pose[6], const double v[6][3],
                     const double len[6], const double L[3][3], double J[6][6])
{
    double E[3][3];
    euler_E(pose[3], pose[4], E);
    for (int i = 0; i < 6; ++i) {
        double u[3], uS[3], c[3];
        for (int k = 0; k < 3; ++k) u[k] = v[i][k] / len[i];
        mul(L, u, uS);
        cross(comp->d.x.plat_m[i], uS, c);
        for (int k = 0; k < 3; ++k) {
            J[i][k] = u[k];
            J[i][3 + k] = c[0] * E[0][k] + c[1] * E[1][k] + c[2] * E[2][k];
        }
    }
}

/* Newton-Raphson from *pose (warm start) to the given leg lengths. Returns the iteration count
 * (>= 0) on convergence, leaving the pose in *pose, or -1 (pose unchanged). */
static int forward_kinematics(const ModelInstance *comp, const double legs[6], double pose[6])
{
    double p[6], v[6][3], len[6], L[3][3], J[6][6], r[6], dp[6];
    memcpy(p, pose, sizeof p);
    for (int it = 0; it <= SP_FK_MAX_ITER; ++it) {
        double worst = 0.0, step = 0.0;
        legs_at(comp, p, v, len, L);
        for (int i = 0; i < 6; ++i) {
            r[i] = len[i] - legs[i];
            if (fabs(r[i]) > worst) worst = fabs(r[i]);
        }
        if (!isfinite(worst)) return -1;
        if (worst <= SP_FK_TOL_M) { memcpy(pose, p, sizeof p); return it; }
        if (it == SP_FK_MAX_ITER) break;
        jacobian(comp, p, v, len, L, J);
        if (!solve6(J, r, dp)) return -1;
        for (int k = 0; k < 6; ++k) if (fabs(dp[k]) > step) step = fabs(dp[k]);
        for (int k = 0; k < 6; ++k) p[k] -= (step > 0.5 ? 0.5 / step : 1.0) * dp[k];
    }
    return -1;
}

/* Pose rates from leg velocities (J^-1 ldot) and pose accelerations J^-1 (lddot - c(p, pdot)),
 * where c_i = (|vdot_i|^2 - ldot_i^2 + v_i . R (Edot etadot x p_i + w x (w x p_i))) / l_i. */
static bool pose_derivatives(ModelInstance *comp)
{
    Internal *x = &comp->d.x;
    double v[6][3], len[6], L[3][3], J[6][6], E[3][3], w[3], edr[3], rhs[6];
    legs_at(comp, x->pose, v, len, L);
    jacobian(comp, x->pose, v, len, L, J);
    if (!solve6(J, x->vel_mps, x->pose_rate)) return false;
    euler_E(x->pose[3], x->pose[4], E);
    mul(E, &x->pose_rate[3], w);
    euler_Edot_rate(x->pose, x->pose_rate, edr);
    for (int i = 0; i < 6; ++i) {
        const double *p = x->plat_m[i];
        double wxp[3], vdot[3], t1[3], t2[3], q_S[3], q[3], ldot;
        cross(w, p, wxp);
        mul_t(L, wxp, vdot);
        for (int k = 0; k < 3; ++k) vdot[k] += x->pose_rate[k];
        ldot = dot(v[i], vdot) / len[i];
        cross(edr, p, t1);
        cross(w, wxp, t2);
        for (int k = 0; k < 3; ++k) q_S[k] = t1[k] + t2[k];
        mul_t(L, q_S, q);
        rhs[i] = x->acc_mps2[i] - (dot(vdot, vdot) - ldot * ldot + dot(v[i], q)) / len[i];
    }
    return solve6(J, rhs, x->pose_acc);
}

/* ---- leg servo ------------------------------------------------------------------------------ */

/* Largest speed towards a stroke end d >= 0 away from which the leg can still stop with
 * deceleration a_max, for the sub-step scheme v1 = v0 + a dt, l1 = l0 + v1 dt: with
 * s = a_max dt^2 and n = the largest integer with s n (n+1)/2 <= d, the travel
 * (n+1) w - s n (n+1)/2 of braking from a per-step travel w = v dt equals d. */
static double brake_speed(double d, double a_max, double dt)
{
    double s = a_max * dt * dt, n, w;
    if (!(d > 0.0)) return 0.0;
    n = floor((sqrt(1.0 + 8.0 * d / s) - 1.0) / 2.0);
    while (n > 0 && s * n * (n + 1) / 2 > d) n -= 1;
    while (s * (n + 1) * (n + 2) / 2 <= d) n += 1;
    w = (d + s * n * (n + 1) / 2) / (n + 1);
    return w / dt;
}

static void servo_substep(ModelInstance *comp, double dt)
{
    Internal *x = &comp->d.x;
    const Variables *p = &comp->d.v;
    const double lmin = p->leg_len_min_m, lmax = p->leg_len_max_m, vmax = p->leg_vel_max_mps;
    const double amax = p->leg_acc_max_mps2, wn = 2.0 * PI * p->servo_bandwidth_hz;
    const double zeta = p->servo_damping;
    for (int i = 0; i < 6; ++i) {
        double sp = *setpoint(&comp->d.v, i), l0 = x->len_m[i], v0 = x->vel_mps[i];
        double a, vd, hi, lo, v1, l1;
        if (sp > lmax) { sp = lmax; x->flags |= SP_FLAG_STROKE; }
        if (sp < lmin) { sp = lmin; x->flags |= SP_FLAG_STROKE; }
        a = wn * wn * (sp - l0) - 2.0 * zeta * wn * v0;
        if (a > amax) { a = amax; x->flags |= SP_FLAG_ACCELERATION; }
        if (a < -amax) { a = -amax; x->flags |= SP_FLAG_ACCELERATION; }
        vd = v0 + a * dt;
        hi = fmin(vmax, brake_speed(lmax - l0, amax, dt));
        lo = fmax(-vmax, -brake_speed(l0 - lmin, amax, dt));
        if (vd > hi || vd < lo) x->flags |= SP_FLAG_VELOCITY;
        /* The acceleration window [v0 - amax dt, v0 + amax dt] always meets [lo, hi] for a
         * viable state (readme.md); should rounding make them miss by ~1e-13 m/s, the
         * acceleration limit wins and the position clamp below absorbs the ~1e-17 m. */
        v1 = fmin(fmax(vd, lo), hi);
        v1 = fmin(fmax(v1, v0 - amax * dt), v0 + amax * dt);
        l1 = l0 + v1 * dt;
        if (l1 >= lmax) { l1 = lmax; x->flags |= SP_FLAG_STROKE; }
        if (l1 <= lmin) { l1 = lmin; x->flags |= SP_FLAG_STROKE; }
        x->acc_mps2[i] = (v1 - v0) / dt;
        x->vel_mps[i] = v1;
        x->len_m[i] = l1;
    }
}

/* ---- outputs -------------------------------------------------------------------------------- */

static void write_outputs(ModelInstance *comp)
{
    Internal *x = &comp->d.x;
    Variables *v = &comp->d.v;
    double L[3][3], E[3][3], w[3], wdot[3], edr[3], a_S[3], r[3] = {0.0, 0.0, -v->head_height_m};
    double t1[3], t2[3], t3[3];
    double *leg_len[6] = {&v->leg1_len_m, &v->leg2_len_m, &v->leg3_len_m,
                          &v->leg4_len_m, &v->leg5_len_m, &v->leg6_len_m};
    double *leg_vel[6] = {&v->leg1_vel_mps, &v->leg2_vel_mps, &v->leg3_vel_mps,
                          &v->leg4_vel_mps, &v->leg5_vel_mps, &v->leg6_vel_mps};
    double *leg_acc[6] = {&v->leg1_acc_mps2, &v->leg2_acc_mps2, &v->leg3_acc_mps2,
                          &v->leg4_acc_mps2, &v->leg5_acc_mps2, &v->leg6_acc_mps2};
    for (int i = 0; i < 6; ++i) {
        *leg_len[i] = x->len_m[i];
        *leg_vel[i] = x->vel_mps[i];
        *leg_acc[i] = x->acc_mps2[i];
    }
    v->pos_x_m = x->pose[0]; v->pos_y_m = x->pose[1]; v->pos_z_m = x->pose[2];
    v->roll_rad = x->pose[3]; v->pitch_rad = x->pose[4]; v->yaw_rad = x->pose[5];
    v->vel_x_mps = x->pose_rate[0]; v->vel_y_mps = x->pose_rate[1]; v->vel_z_mps = x->pose_rate[2];
    v->roll_rate_radps = x->pose_rate[3]; v->pitch_rate_radps = x->pose_rate[4];
    v->yaw_rate_radps = x->pose_rate[5];
    v->acc_x_mps2 = x->pose_acc[0]; v->acc_y_mps2 = x->pose_acc[1]; v->acc_z_mps2 = x->pose_acc[2];
    v->roll_acc_radps2 = x->pose_acc[3]; v->pitch_acc_radps2 = x->pose_acc[4];
    v->yaw_acc_radps2 = x->pose_acc[5];

    /* head: a_S = L a_o + wdot x r + w x (w x r); f = a_S - L g_I, g_I = (0, 0, g) */
    rot_L(x->pose[3], x->pose[4], x->pose[5], L);
    euler_E(x->pose[3], x->pose[4], E);
    mul(E, &x->pose_rate[3], w);
    mul(E, &x->pose_acc[3], wdot);
    euler_Edot_rate(x->pose, x->pose_rate, edr);
    for (int k = 0; k < 3; ++k) wdot[k] += edr[k];
    mul(L, x->pose_acc, a_S);
    cross(wdot, r, t1);
    cross(w, r, t2);
    cross(w, t2, t3);
    v->head_specific_force_x_mps2 = a_S[0] + t1[0] + t3[0] - v->gravity_mps2 * L[0][2];
    v->head_specific_force_y_mps2 = a_S[1] + t1[1] + t3[1] - v->gravity_mps2 * L[1][2];
    v->head_specific_force_z_mps2 = a_S[2] + t1[2] + t3[2] - v->gravity_mps2 * L[2][2];
    v->head_angular_velocity_x_radps = w[0];
    v->head_angular_velocity_y_radps = w[1];
    v->head_angular_velocity_z_radps = w[2];
    v->limit_flags = x->flags;
    v->fk_iterations = x->fk_iterations;
}

/* ---- the three model functions ------------------------------------------------------------ */

static bool check(ModelInstance *comp, const char *name, double value, double lo, double hi,
                  bool lo_open, const char *unit)
{
    if (isfinite(value) && (lo_open ? value > lo : value >= lo) && value <= hi) return true;
    logError(comp, "parameter %s = %g %s is invalid: expected %s %g and <= %g %s", name, value, unit,
             lo_open ? ">" : ">=", lo, hi, unit);
    return false;
}

Status model_initialize(ModelInstance *comp)
{
    Variables *p = &comp->d.v;
    Internal *x = &comp->d.x;
    double a[6], b[6], pose0[6] = {0}, v[6][3], len[6], L[3][3], J[6][6], rhs[6] = {0}, dummy[6];
    bool ok = true;
    ok &= check(comp, "base_radius_m", p->base_radius_m, 0.0, 100.0, true, "m");
    ok &= check(comp, "platform_radius_m", p->platform_radius_m, 0.0, 100.0, true, "m");
    ok &= check(comp, "neutral_height_m", p->neutral_height_m, 0.0, 100.0, true, "m");
    ok &= check(comp, "head_height_m", p->head_height_m, -10.0, 10.0, false, "m");
    ok &= check(comp, "leg_len_min_m", p->leg_len_min_m, 0.0, 100.0, true, "m");
    ok &= check(comp, "leg_len_max_m", p->leg_len_max_m, p->leg_len_min_m, 100.0, true, "m");
    ok &= check(comp, "leg_vel_max_mps", p->leg_vel_max_mps, 0.0, 100.0, true, "m/s");
    ok &= check(comp, "leg_acc_max_mps2", p->leg_acc_max_mps2, 0.0, 1000.0, true, "m/s2");
    /* semi-implicit Euler at SP_DT_MAX_S stays accurate (wn dt <= 0.3) up to 190 Hz */
    ok &= check(comp, "servo_bandwidth_hz", p->servo_bandwidth_hz, 0.0, 190.0, true, "Hz");
    ok &= check(comp, "servo_damping", p->servo_damping, 0.0, 10.0, true, "1");
    ok &= check(comp, "gravity_mps2", p->gravity_mps2, 0.0, 100.0, false, "m/s2");
    base_angles(p, a);
    platform_angles(p, b);
    for (int i = 0; i < 6; ++i) {
        static const char *bn[6] = {"base_joint_angle_1_rad", "base_joint_angle_2_rad",
                                    "base_joint_angle_3_rad", "base_joint_angle_4_rad",
                                    "base_joint_angle_5_rad", "base_joint_angle_6_rad"};
        static const char *pn[6] = {"platform_joint_angle_1_rad", "platform_joint_angle_2_rad",
                                    "platform_joint_angle_3_rad", "platform_joint_angle_4_rad",
                                    "platform_joint_angle_5_rad", "platform_joint_angle_6_rad"};
        ok &= check(comp, bn[i], a[i], -2.0 * PI, 2.0 * PI, false, "rad");
        ok &= check(comp, pn[i], b[i], -2.0 * PI, 2.0 * PI, false, "rad");
    }
    if (!ok) return Error;

    memset(x, 0, sizeof *x);
    for (int i = 0; i < 6; ++i) {
        x->base_m[i][0] = p->base_radius_m * cos(a[i]);
        x->base_m[i][1] = p->base_radius_m * sin(a[i]);
        x->plat_m[i][0] = p->platform_radius_m * cos(b[i]);
        x->plat_m[i][1] = p->platform_radius_m * sin(b[i]);
    }
    legs_at(comp, pose0, v, len, L);
    for (int i = 0; i < 6; ++i) {
        if (len[i] < p->leg_len_min_m || len[i] > p->leg_len_max_m) {
            logError(comp, "geometry cannot reach neutral: leg %d is %.6f m at neutral, outside "
                     "[leg_len_min_m, leg_len_max_m] = [%g, %g] m (check neutral_height_m, the radii "
                     "and the joint angles)", i + 1, len[i], p->leg_len_min_m, p->leg_len_max_m);
            return Error;
        }
        x->len_m[i] = len[i];
    }
    jacobian(comp, pose0, v, len, L, J);
    if (!solve6(J, rhs, dummy)) {
        logError(comp, "geometry is singular at neutral (leg Jacobian not invertible): check the "
                 "base_joint_angle_*_rad and platform_joint_angle_*_rad parameters");
        return Error;
    }
    write_outputs(comp);
    return OK;
}

Status model_do_step(ModelInstance *comp, double h_s)
{
    Internal *x = &comp->d.x;
    int n = (int)ceil(h_s / SP_DT_MAX_S - 1e-9);
    double dt;
    if (n < 1) n = 1;
    dt = h_s / n;
    for (int i = 0; i < 6; ++i) {
        if (!isfinite(*setpoint(&comp->d.v, i))) {
            logError(comp, "input %s is not finite (%g)", setpoint_name(i), *setpoint(&comp->d.v, i));
            return Error;
        }
    }
    x->flags = 0;
    x->fk_iterations = 0;
    for (int k = 0; k < n; ++k) {
        double guess[6];
        int it;
        servo_substep(comp, dt);
        for (int j = 0; j < 6; ++j) guess[j] = x->pose[j] + x->pose_rate[j] * dt;
        it = forward_kinematics(comp, x->len_m, guess);
        if (it >= 0) {
            /* a jump means Newton crossed a singularity into another assembly mode: reject */
            for (int j = 0; j < 6; ++j) if (fabs(guess[j] - x->pose[j]) > SP_FK_MAX_JUMP) it = -1;
        }
        if (it < 0) {
            /* restart from neutral: finds the assembly mode of the neutral pose, if any */
            x->flags |= SP_FLAG_FK;
            memset(guess, 0, sizeof guess);
            it = forward_kinematics(comp, x->len_m, guess);
            if (it >= 0 && !(guess[2] < comp->d.v.neutral_height_m)) it = -1;  /* S below base */
        }
        if (it < 0) {
            memset(x->pose_rate, 0, sizeof x->pose_rate);
            memset(x->pose_acc, 0, sizeof x->pose_acc);
            x->held = 1;
            continue;
        }
        if (it > x->fk_iterations) x->fk_iterations = it;
        memcpy(x->pose, guess, sizeof guess);
        x->held = 0;
        if (!pose_derivatives(comp)) {
            x->flags |= SP_FLAG_FK;
            memset(x->pose_rate, 0, sizeof x->pose_rate);
            memset(x->pose_acc, 0, sizeof x->pose_acc);
        }
    }
    write_outputs(comp);
    return OK;
}

Status model_update_outputs(ModelInstance *comp)
{
    write_outputs(comp);
    return OK;
}
