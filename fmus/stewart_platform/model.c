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

/* ---- rigid-body model (readme.md "Rigid-body model") ----------------------------------------
 *
 * State: pose (o, eta) in x->pose, the velocity o' of S's origin (I axes) in x->pose_rate[0..2]
 * and the body angular velocity omega (S axes) in x->omega_S. Generalised velocity
 * nu = (o', omega); leg rates l' = J nu with J's row i = [u_i^T, (p_i x L u_i)^T], so the legs'
 * forces f on the platform give the wrench J^T f about S's origin (force in I, moment in S). */

/* Cholesky solve of the symmetric positive-definite A x = b (6x6); false if not positive definite. */
static bool chol_solve6(const double A[6][6], const double b[6], double x[6])
{
    double Lc[6][6] = {{0}}, y[6];
    for (int j = 0; j < 6; ++j) {
        double s = A[j][j];
        for (int k = 0; k < j; ++k) s -= Lc[j][k] * Lc[j][k];
        if (!(s > 0.0)) return false;
        Lc[j][j] = sqrt(s);
        for (int i = j + 1; i < 6; ++i) {
            double t = A[i][j];
            for (int k = 0; k < j; ++k) t -= Lc[i][k] * Lc[j][k];
            Lc[i][j] = t / Lc[j][j];
        }
    }
    for (int i = 0; i < 6; ++i) {
        double s = b[i];
        for (int k = 0; k < i; ++k) s -= Lc[i][k] * y[k];
        y[i] = s / Lc[i][i];
    }
    for (int i = 5; i >= 0; --i) {
        double s = y[i];
        for (int k = i + 1; k < 6; ++k) s -= Lc[k][i] * x[k];
        x[i] = s / Lc[i][i];
    }
    return true;
}

/* What one evaluation of the equations of motion gives besides the state derivative. */
typedef struct {
    double len[6], ldot[6], lddot[6];   /* leg lengths, rates, accelerations */
    double force[6];                    /* leg forces on the platform along u_i, N */
    double nudot[6];                    /* (o'', omega') */
    double u_z[6];                      /* vertical component of each leg's unit vector */
    double J[6][6];                     /* leg Jacobian, l' = J nu */
    double Mb[6][6];                    /* the body's mass matrix about S's origin (no actuators) */
} DynAux;

/* Equations of motion at state s = (pose[6], o'[3], omega_S[3]) with the drive forces Fd
 * (motor torque times 2 pi N / p, along each leg) held: ds = d s / dt. With the axial mass m_a
 * (reflected rotor inertia + leg mass) each leg pushes the platform with
 *     f_i = Fd_i - F_fric(l'_i) + m_l g u_z,i - m_a l''_i,    l''_i = J_i nu' + c_i,
 * and the body obeys M_b nu' + b - G = J^T f (Newton-Euler about S's origin with the centre of
 * mass at c in S), so (M_b + m_a J^T J) nu' = J^T (Fd - F_fric + m_l g u_z - m_a c) + G - b. */
static bool dyn_eval(const ModelInstance *comp, const double s[12], const double Fd[6], double ds[12],
                     DynAux *aux)
{
    const Internal *x = &comp->d.x;
    const Variables *p = &comp->d.v;
    const double m = p->payload_mass_kg, g = p->gravity_mps2, ma = x->axial_mass_kg;
    const double ml = p->leg_moving_mass_kg, Fc = p->coulomb_friction_N;
    const double bv = p->viscous_friction_Nspm, vs = p->friction_velocity_mps;
    const double *c = x->com_S, *w = &s[9];
    double L[3][3], o[3] = {s[0], s[1], s[2] - p->neutral_height_m}, J[6][6], M[6][6], rhs[6];
    double Fleg[6], cterm[6], wxc[3], wwc[3], Iw[3], wIw[3], cwwc[3], gS[3], A[3][3], cx[3][3];
    double ct, cf, sf, tt;
    rot_L(s[3], s[4], s[5], L);
    for (int i = 0; i < 6; ++i) {
        const double *pi = x->plat_m[i];
        double Rp[3], v[3], len, u[3], uS[3], jr[3], wxp[3], wwp[3], vp[3], vpS[3], ldot, fr;
        mul_t(L, pi, Rp);
        for (int k = 0; k < 3; ++k) v[k] = o[k] + Rp[k] - x->base_m[i][k];
        len = sqrt(dot(v, v));
        for (int k = 0; k < 3; ++k) u[k] = v[k] / len;
        mul(L, u, uS);
        cross(pi, uS, jr);
        for (int k = 0; k < 3; ++k) { J[i][k] = u[k]; J[i][3 + k] = jr[k]; }
        cross(w, pi, wxp);
        cross(w, wxp, wwp);
        mul_t(L, wxp, vpS);
        for (int k = 0; k < 3; ++k) vp[k] = s[6 + k] + vpS[k];
        ldot = dot(u, vp);
        cterm[i] = (dot(vp, vp) - ldot * ldot) / len + dot(uS, wwp);
        fr = Fc * tanh(ldot / vs) + bv * ldot;
        Fleg[i] = Fd[i] - fr + ml * g * u[2];
        aux->len[i] = len;
        aux->ldot[i] = ldot;
        aux->u_z[i] = u[2];
    }
    /* body mass matrix about S's origin: [[m 1, -m R [c]x], [m [c]x L, I - m [c]x [c]x]] */
    cx[0][0] = 0.0;   cx[0][1] = -c[2]; cx[0][2] = c[1];
    cx[1][0] = c[2];  cx[1][1] = 0.0;   cx[1][2] = -c[0];
    cx[2][0] = -c[1]; cx[2][1] = c[0];  cx[2][2] = 0.0;
    for (int r = 0; r < 3; ++r)
        for (int k = 0; k < 3; ++k)
            A[r][k] = -m * (L[0][r] * cx[0][k] + L[1][r] * cx[1][k] + L[2][r] * cx[2][k]);  /* -m R [c]x */
    for (int r = 0; r < 3; ++r) {
        for (int k = 0; k < 3; ++k) {
            double cc = cx[r][0] * cx[0][k] + cx[r][1] * cx[1][k] + cx[r][2] * cx[2][k];
            M[r][k] = r == k ? m : 0.0;
            M[r][3 + k] = A[r][k];
            M[3 + r][k] = A[k][r];
            M[3 + r][3 + k] = x->inertia_S[r][k] - m * cc;
        }
    }
    memcpy(aux->J, J, sizeof aux->J);
    memcpy(aux->Mb, M, sizeof aux->Mb);
    for (int r = 0; r < 6; ++r) {
        for (int k = r; k < 6; ++k) {
            double t = 0.0;
            for (int i = 0; i < 6; ++i) t += J[i][r] * J[i][k];
            M[r][k] += ma * t;
            if (k != r) M[k][r] = M[r][k];
        }
    }
    /* bias and gravity: b = [m R (w x (w x c)); w x I w + m c x (w x (w x c))], G = [m g_I; c x m L g_I] */
    cross(w, c, wxc);
    cross(w, wxc, wwc);
    mul(x->inertia_S, w, Iw);
    cross(w, Iw, wIw);
    cross(c, wwc, cwwc);
    for (int k = 0; k < 3; ++k) gS[k] = m * g * L[k][2];
    {
        double Rwwc[3], cg[3];
        mul_t(L, wwc, Rwwc);
        cross(c, gS, cg);
        for (int r = 0; r < 6; ++r) {
            double t = 0.0;
            for (int i = 0; i < 6; ++i) t += J[i][r] * (Fleg[i] - ma * cterm[i]);
            rhs[r] = t;
        }
        for (int k = 0; k < 3; ++k) {
            rhs[k] += (k == 2 ? m * g : 0.0) - m * Rwwc[k];
            rhs[3 + k] += cg[k] - wIw[k] - m * cwwc[k];
        }
    }
    if (!chol_solve6(M, rhs, aux->nudot)) return false;
    for (int i = 0; i < 6; ++i) {
        double jn = 0.0;
        for (int k = 0; k < 6; ++k) jn += J[i][k] * aux->nudot[k];
        aux->lddot[i] = jn + cterm[i];
        aux->force[i] = Fleg[i] - ma * aux->lddot[i];
    }
    /* eta' = E^-1 omega */
    cf = cos(s[3]); sf = sin(s[3]); ct = cos(s[4]);
    if (!(fabs(ct) > 1e-6)) return false;
    tt = (sf * w[1] + cf * w[2]) / ct;
    for (int k = 0; k < 3; ++k) ds[k] = s[6 + k];
    ds[3] = w[0] + sin(s[4]) * tt;
    ds[4] = cf * w[1] - sf * w[2];
    ds[5] = tt;
    for (int k = 0; k < 6; ++k) ds[6 + k] = aux->nudot[k];
    return true;
}

/* Leg lengths and rates at state s (what the drives' encoders measure). */
static void leg_rates(const ModelInstance *comp, const double s[12], double len[6], double ldot[6])
{
    const Internal *x = &comp->d.x;
    double L[3][3], o[3] = {s[0], s[1], s[2] - comp->d.v.neutral_height_m};
    rot_L(s[3], s[4], s[5], L);
    for (int i = 0; i < 6; ++i) {
        double Rp[3], v[3], wxp[3], vpS[3], vp[3];
        mul_t(L, x->plat_m[i], Rp);
        for (int k = 0; k < 3; ++k) v[k] = o[k] + Rp[k] - x->base_m[i][k];
        len[i] = sqrt(dot(v, v));
        cross(&s[9], x->plat_m[i], wxp);
        mul_t(L, wxp, vpS);
        for (int k = 0; k < 3; ++k) vp[k] = s[6 + k] + vpS[k];
        ldot[i] = dot(v, vp) / len[i];
    }
}

static void dyn_pack(const Internal *x, double s[12])
{
    memcpy(s, x->pose, 6 * sizeof(double));
    memcpy(&s[6], x->pose_rate, 3 * sizeof(double));
    memcpy(&s[9], x->omega_S, 3 * sizeof(double));
}

/* Outputs of the rigid body from the state and one evaluation at it: pose rates (Euler rates),
 * pose accelerations eta'' = E^-1 (omega' - E' eta'), leg lengths, rates, accelerations, forces. */
static void dyn_store(Internal *x, const double s[12], const double ds[12], const DynAux *aux)
{
    double edr[3], rhs[3];
    memcpy(x->pose, s, 6 * sizeof(double));
    memcpy(x->pose_rate, ds, 6 * sizeof(double));
    memcpy(x->omega_S, &s[9], 3 * sizeof(double));
    memcpy(x->nudot, aux->nudot, sizeof x->nudot);
    for (int k = 0; k < 3; ++k) x->pose_acc[k] = aux->nudot[k];
    euler_Edot_rate(x->pose, x->pose_rate, edr);
    for (int k = 0; k < 3; ++k) rhs[k] = aux->nudot[3 + k] - edr[k];
    /* E is upper-triangular after the first row: solve rows 2-3 for (theta'', psi''), then row 1 */
    {
        double cf = cos(s[3]), sf = sin(s[3]), ct = cos(s[4]);
        double psi2 = (sf * rhs[1] + cf * rhs[2]) / ct;
        x->pose_acc[4] = cf * rhs[1] - sf * rhs[2];
        x->pose_acc[5] = psi2;
        x->pose_acc[3] = rhs[0] + sin(s[4]) * psi2;
    }
    for (int i = 0; i < 6; ++i) {
        x->len_m[i] = aux->len[i];
        x->vel_mps[i] = aux->ldot[i];
        x->acc_mps2[i] = aux->lddot[i];
        x->force_N[i] = aux->force[i];
    }
}

/* Electrical power of each drive at the output instant: P = tau w_m / eta motoring, tau w_m eta
 * regenerating. */
static void dyn_power(ModelInstance *comp)
{
    Internal *x = &comp->d.x;
    const double eta = comp->d.v.drive_efficiency;
    for (int i = 0; i < 6; ++i) {
        double pm = x->torque_Nm[i] * x->screw_radpm * x->vel_mps[i];
        x->power_W[i] = pm >= 0.0 ? pm / eta : pm * eta;
    }
}

/* One sample of the six cascade drives (position P with velocity feed-forward -> velocity PI
 * with conditional-integration anti-windup -> torque limit -> first-order current loop),
 * measured at the start of the sub-step, the torque command held over it. The current loop's
 * response to that held command is exact: tau_mean is its mean over the sub-step (what the
 * rigid body integrates: the same impulse), x->torque_Nm its value at the end. ref, vref and fff:
 * the interpolated position reference, the velocity reference (the setpoint's velocity over the
 * step through the feed-forward filter) and the feed-forward force (ff_forces). */
static void drive_sample(ModelInstance *comp, const double ref[6], const double vref[6],
                         const double fff[6], double dt, double tau_mean[6])
{
    Internal *x = &comp->d.x;
    const Variables *p = &comp->d.v;
    const double kp = 2.0 * PI * p->position_loop_bandwidth_hz;
    const double wv = 2.0 * PI * p->velocity_loop_bandwidth_hz;
    const double wi = 2.0 * PI * p->velocity_loop_integral_hz;
    const double vmax = p->motor_speed_max_radps / x->screw_radpm;
    const double tpk = p->motor_torque_peak_Nm;
    const double a = 2.0 * PI * p->current_loop_bandwidth_hz * dt, ac = 1.0 - exp(-a), am = ac / a;
    const double at = 1.0 - exp(-dt / p->thermal_time_constant_s);
    for (int i = 0; i < 6; ++i) {
        double vcmd, e, tcmd, F;
        if (p->torque_off) {
            x->vel_int_m[i] = 0.0;
            x->torque_Nm[i] = 0.0;
            tau_mean[i] = 0.0;
        } else {
            vcmd = vref[i] + kp * (ref[i] - x->len_m[i]);
            if (vcmd > vmax) { vcmd = vmax; x->flags |= SP_FLAG_SPEED; }
            if (vcmd < -vmax) { vcmd = -vmax; x->flags |= SP_FLAG_SPEED; }
            e = vcmd - x->vel_mps[i];
            F = x->tuning_mass_kg * wv * (e + wi * x->vel_int_m[i]);
            tcmd = (F + fff[i]) / x->screw_radpm;
            if (tcmd > tpk || tcmd < -tpk) {
                tcmd = tcmd > 0.0 ? tpk : -tpk;
                x->saturated[i] = 1;
                x->flags |= SP_FLAG_TORQUE;
                /* anti-windup: integrate only what drives the torque back from its limit */
                if (e * tcmd < 0.0) x->vel_int_m[i] += e * dt;
            } else {
                x->vel_int_m[i] += e * dt;
            }
            tau_mean[i] = tcmd + (x->torque_Nm[i] - tcmd) * am;
            x->torque_Nm[i] += (tcmd - x->torque_Nm[i]) * ac;
        }
        {
            double in = x->torque_Nm[i] / p->motor_torque_cont_Nm;
            x->thermal[i] += (in * in - x->thermal[i]) * at;
        }
    }
}

/* The drives' acceleration feed-forward (model-based torque precontrol): the leg forces that give
 * the legs the setpoint's acceleration aff at the body's state, f = J^-T M_b J^-1 aff + m_a aff,
 * plus the friction at the setpoint's velocity (aux from an evaluation at the state). The motion
 * controller is configured with the payload's mass properties, as a motion system is
 * commissioned for its cockpit; the feedback gains stay tuned for tuning_payload_mass_kg.
 * Velocity products and gravity are left to the feedback (the integrators hold the statics).
 * Scaled by acceleration_feedforward (0: none). */
static bool ff_forces(const ModelInstance *comp, const DynAux *aux, const double vff[6], const double aff[6],
                      double fff[6])
{
    const Variables *p = &comp->d.v;
    const double ma = comp->d.x.axial_mass_kg;
    double nud[6], z[6], JT[6][6];
    if (!(p->acceleration_feedforward > 0.0)) {
        for (int i = 0; i < 6; ++i) fff[i] = 0.0;
        return true;
    }
    if (!solve6(aux->J, aff, nud)) return false;
    for (int r = 0; r < 6; ++r) {
        double t = 0.0;
        for (int c = 0; c < 6; ++c) {
            t += aux->Mb[r][c] * nud[c];
            JT[r][c] = aux->J[c][r];
        }
        z[r] = t;
    }
    if (!solve6(JT, z, fff)) return false;
    for (int i = 0; i < 6; ++i) {
        const double v = vff[i];
        fff[i] = p->acceleration_feedforward * (fff[i] + ma * aff[i]
                 + p->coulomb_friction_N * tanh(v / p->friction_velocity_mps) + p->viscous_friction_Nspm * v);
    }
    return true;
}

static Status rigid_fail(ModelInstance *comp, const char *what)
{
    logError(comp, "rigid_body: %s (pose x %g, y %g, z %g m, roll %g, pitch %g, yaw %g rad)",
             what, comp->d.x.pose[0], comp->d.x.pose[1], comp->d.x.pose[2],
             comp->d.x.pose[3], comp->d.x.pose[4], comp->d.x.pose[5]);
    return Error;
}

static Status rigid_step(ModelInstance *comp, double h_s)
{
    Internal *x = &comp->d.x;
    const Variables *p = &comp->d.v;
    int n = (int)ceil(h_s / SP_DYN_DT_MAX_S - 1e-9);
    double dt, sp[6], vffs[6], aff[6], fff[6], s[12], ds[12], Fd[6];
    DynAux aux;
    const double aflt = 1.0 - exp(-2.0 * PI * p->reference_filter_hz * h_s);
    if (n < 1) n = 1;
    dt = h_s / n;
    x->flags = 0;
    x->fk_iterations = 0;
    for (int i = 0; i < 6; ++i) {
        double v = *setpoint(&comp->d.v, i);
        x->saturated[i] = 0;
        if (v > p->leg_len_max_m) { v = p->leg_len_max_m; x->flags |= SP_FLAG_STROKE; }
        if (v < p->leg_len_min_m) { v = p->leg_len_min_m; x->flags |= SP_FLAG_STROKE; }
        /* the reference: the setpoint through the first-order reference filter; its velocity and
         * acceleration over the step are fed forward (all three delayed alike, so the filter
         * itself leaves no tracking error for the loops to correct) */
        sp[i] = x->sp_prev_m[i] + (v - x->sp_prev_m[i]) * aflt;
        vffs[i] = (sp[i] - x->sp_prev_m[i]) / h_s;
        aff[i] = (vffs[i] - x->vff_prev_mps[i]) / h_s;
    }
    dyn_pack(x, s);
    for (int i = 0; i < 6; ++i) Fd[i] = x->torque_Nm[i] * x->screw_radpm;
    if (!dyn_eval(comp, s, Fd, ds, &aux)) return rigid_fail(comp, "mass matrix not positive definite or pitch at +-90 deg");
    if (!ff_forces(comp, &aux, vffs, aff, fff)) return rigid_fail(comp, "leg Jacobian singular");
    for (int k = 0; k < n; ++k) {
        double ref[6], tau[6], k1[12], k2[12], k3[12], k4[12], t[12];
        for (int i = 0; i < 6; ++i) ref[i] = x->sp_prev_m[i] + (sp[i] - x->sp_prev_m[i]) * k / n;
        drive_sample(comp, ref, vffs, fff, dt, tau);
        for (int i = 0; i < 6; ++i) Fd[i] = tau[i] * x->screw_radpm;
        /* classical RK4 with the drive forces held */
        if (!dyn_eval(comp, s, Fd, k1, &aux)) return rigid_fail(comp, "mass matrix not positive definite or pitch at +-90 deg");
        for (int j = 0; j < 12; ++j) t[j] = s[j] + 0.5 * dt * k1[j];
        if (!dyn_eval(comp, t, Fd, k2, &aux)) return rigid_fail(comp, "mass matrix not positive definite or pitch at +-90 deg");
        for (int j = 0; j < 12; ++j) t[j] = s[j] + 0.5 * dt * k2[j];
        if (!dyn_eval(comp, t, Fd, k3, &aux)) return rigid_fail(comp, "mass matrix not positive definite or pitch at +-90 deg");
        for (int j = 0; j < 12; ++j) t[j] = s[j] + dt * k3[j];
        if (!dyn_eval(comp, t, Fd, k4, &aux)) return rigid_fail(comp, "mass matrix not positive definite or pitch at +-90 deg");
        for (int j = 0; j < 12; ++j) s[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
        /* the drives measure the new leg lengths and rates */
        if (k + 1 < n) leg_rates(comp, s, x->len_m, x->vel_mps);
        for (int j = 0; j < 12; ++j) {
            if (!isfinite(s[j])) return rigid_fail(comp, "state not finite");
        }
    }
    /* the output instant: the state at the end of the step with the torque there */
    for (int i = 0; i < 6; ++i) Fd[i] = x->torque_Nm[i] * x->screw_radpm;
    if (!dyn_eval(comp, s, Fd, ds, &aux)) return rigid_fail(comp, "mass matrix not positive definite or pitch at +-90 deg");
    dyn_store(x, s, ds, &aux);
    for (int i = 0; i < 6; ++i) {
        x->sp_prev_m[i] = sp[i];
        x->vff_prev_mps[i] = vffs[i];
        if (x->len_m[i] > p->leg_len_max_m || x->len_m[i] < p->leg_len_min_m) x->flags |= SP_FLAG_STROKE;
    }
    dyn_power(comp);
    return OK;
}

/* Initial state of the rigid body: neutral, at rest, in static equilibrium: the legs carry
 * J^T f = -G and the drives' integrators and torques hold that (a settled engage). */
static Status rigid_initialize(ModelInstance *comp)
{
    Internal *x = &comp->d.x;
    Variables *p = &comp->d.v;
    const double G_r = 2.0 * PI * p->gear_ratio / p->ballscrew_pitch_m;
    const double wv = 2.0 * PI * p->velocity_loop_bandwidth_hz;
    const double wi = 2.0 * PI * p->velocity_loop_integral_hz;
    const double h0 = p->neutral_height_m;
    double s[12] = {0}, ds[12], zero[6] = {0}, Fd[6], JT[6][6], rhs[6], fstat[6];
    double v[6][3], len[6], L[3][3], l0 = 0.0;
    DynAux aux;
    const double I[6] = {p->payload_inertia_xx_kgm2, p->payload_inertia_yy_kgm2,
                         p->payload_inertia_zz_kgm2, p->payload_inertia_xy_kgm2,
                         p->payload_inertia_xz_kgm2, p->payload_inertia_yz_kgm2};
    double m2, m3;
    x->inertia_S[0][0] = I[0]; x->inertia_S[1][1] = I[1]; x->inertia_S[2][2] = I[2];
    x->inertia_S[0][1] = x->inertia_S[1][0] = I[3];
    x->inertia_S[0][2] = x->inertia_S[2][0] = I[4];
    x->inertia_S[1][2] = x->inertia_S[2][1] = I[5];
    m2 = I[0] * I[1] - I[3] * I[3];
    m3 = I[0] * (I[1] * I[2] - I[5] * I[5]) - I[3] * (I[3] * I[2] - I[5] * I[4])
         + I[4] * (I[3] * I[5] - I[1] * I[4]);
    if (!(I[0] > 0.0 && m2 > 0.0 && m3 > 0.0)) {
        logError(comp, "parameters payload_inertia_*_kgm2: the inertia tensor [[%g, %g, %g], [%g, %g, %g], "
                 "[%g, %g, %g]] kg.m2 is not positive definite", I[0], I[3], I[4], I[3], I[1], I[5],
                 I[4], I[5], I[2]);
        return Error;
    }
    x->com_S[0] = p->payload_com_x_m; x->com_S[1] = p->payload_com_y_m; x->com_S[2] = p->payload_com_z_m;
    x->screw_radpm = G_r;
    x->axial_mass_kg = p->rotor_inertia_kgm2 * G_r * G_r + p->leg_moving_mass_kg;
    legs_at(comp, s, v, len, L);
    for (int i = 0; i < 6; ++i) l0 += len[i] / 6.0;
    /* a heave of the body moves every leg by h0/l0 of it: a leg's share of a mass m is m (l0/h0)^2 / 6 */
    x->tuning_mass_kg = x->axial_mass_kg + p->tuning_payload_mass_kg * (l0 / h0) * (l0 / h0) / 6.0;
    /* statics: J^T f = -G with G = [m g_I; c x (m g_I)] at neutral (L = 1) */
    if (!dyn_eval(comp, s, zero, ds, &aux)) {
        logError(comp, "rigid_body: the mass matrix at neutral is not positive definite (check payload_mass_kg, "
                 "payload_inertia_*_kgm2, rotor_inertia_kgm2)");
        return Error;
    }
    for (int i = 0; i < 6; ++i) {
        double Rp[3] = {x->plat_m[i][0], x->plat_m[i][1], x->plat_m[i][2]}, u[3], jr[3];
        for (int k = 0; k < 3; ++k) u[k] = v[i][k] / len[i];
        cross(Rp, u, jr);
        for (int k = 0; k < 3; ++k) { JT[k][i] = u[k]; JT[3 + k][i] = jr[k]; }
    }
    {
        const double m = p->payload_mass_kg, g = p->gravity_mps2, *c = x->com_S;
        double gI[3] = {0.0, 0.0, m * g}, cg[3];
        cross(c, gI, cg);
        for (int k = 0; k < 3; ++k) { rhs[k] = -gI[k]; rhs[3 + k] = -cg[k]; }
    }
    if (!solve6(JT, rhs, fstat)) {
        logError(comp, "rigid_body: the leg Jacobian at neutral is singular");
        return Error;
    }
    for (int i = 0; i < 6; ++i) {
        double Fdi = fstat[i] - p->leg_moving_mass_kg * p->gravity_mps2 * aux.u_z[i];
        double tau = Fdi / G_r;
        if (!(fabs(tau) <= p->motor_torque_peak_Nm)) {
            logError(comp, "rigid_body: the drives cannot hold the payload at neutral: leg %d needs %.1f N "
                     "(motor torque %.2f N.m) > motor_torque_peak_Nm = %g N.m (check payload_mass_kg, "
                     "payload_com_*_m, ballscrew_pitch_m, gear_ratio)", i + 1, Fdi, tau,
                     p->motor_torque_peak_Nm);
            return Error;
        }
        Fd[i] = Fdi;
        x->torque_Nm[i] = tau;
        x->vel_int_m[i] = Fdi / (x->tuning_mass_kg * wv * wi);
        x->sp_prev_m[i] = len[i];          /* settled at neutral, whatever the inputs' start values */
        x->vff_prev_mps[i] = 0.0;
    }
    if (!dyn_eval(comp, s, Fd, ds, &aux)) return Error;
    dyn_store(x, s, ds, &aux);
    dyn_power(comp);
    return OK;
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
    {
        double *force[6] = {&v->leg1_force_N, &v->leg2_force_N, &v->leg3_force_N,
                            &v->leg4_force_N, &v->leg5_force_N, &v->leg6_force_N};
        double *torque[6] = {&v->motor1_torque_Nm, &v->motor2_torque_Nm, &v->motor3_torque_Nm,
                             &v->motor4_torque_Nm, &v->motor5_torque_Nm, &v->motor6_torque_Nm};
        double *power[6] = {&v->leg1_power_W, &v->leg2_power_W, &v->leg3_power_W,
                            &v->leg4_power_W, &v->leg5_power_W, &v->leg6_power_W};
        double *thermal[6] = {&v->leg1_thermal_load, &v->leg2_thermal_load, &v->leg3_thermal_load,
                              &v->leg4_thermal_load, &v->leg5_thermal_load, &v->leg6_thermal_load};
        bool *sat[6] = {&v->leg1_saturated, &v->leg2_saturated, &v->leg3_saturated,
                        &v->leg4_saturated, &v->leg5_saturated, &v->leg6_saturated};
        v->power_total_W = 0.0;
        for (int i = 0; i < 6; ++i) {
            *force[i] = x->force_N[i];
            *torque[i] = x->torque_Nm[i];
            *power[i] = x->power_W[i];
            *thermal[i] = x->thermal[i];
            *sat[i] = x->saturated[i] != 0;
            v->power_total_W += x->power_W[i];
        }
    }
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
    ok &= check(comp, "payload_mass_kg", p->payload_mass_kg, 0.0, 1e5, true, "kg");
    ok &= check(comp, "payload_com_x_m", p->payload_com_x_m, -10.0, 10.0, false, "m");
    ok &= check(comp, "payload_com_y_m", p->payload_com_y_m, -10.0, 10.0, false, "m");
    ok &= check(comp, "payload_com_z_m", p->payload_com_z_m, -10.0, 10.0, false, "m");
    ok &= check(comp, "payload_inertia_xx_kgm2", p->payload_inertia_xx_kgm2, 0.0, 1e6, true, "kg.m2");
    ok &= check(comp, "payload_inertia_yy_kgm2", p->payload_inertia_yy_kgm2, 0.0, 1e6, true, "kg.m2");
    ok &= check(comp, "payload_inertia_zz_kgm2", p->payload_inertia_zz_kgm2, 0.0, 1e6, true, "kg.m2");
    ok &= check(comp, "payload_inertia_xy_kgm2", p->payload_inertia_xy_kgm2, -1e6, 1e6, false, "kg.m2");
    ok &= check(comp, "payload_inertia_xz_kgm2", p->payload_inertia_xz_kgm2, -1e6, 1e6, false, "kg.m2");
    ok &= check(comp, "payload_inertia_yz_kgm2", p->payload_inertia_yz_kgm2, -1e6, 1e6, false, "kg.m2");
    ok &= check(comp, "leg_moving_mass_kg", p->leg_moving_mass_kg, 0.0, 1e4, false, "kg");
    ok &= check(comp, "ballscrew_pitch_m", p->ballscrew_pitch_m, 0.0, 1.0, true, "m");
    ok &= check(comp, "gear_ratio", p->gear_ratio, 0.0, 1000.0, true, "1");
    ok &= check(comp, "rotor_inertia_kgm2", p->rotor_inertia_kgm2, 0.0, 10.0, false, "kg.m2");
    ok &= check(comp, "viscous_friction_Nspm", p->viscous_friction_Nspm, 0.0, 1e7, false, "N.s/m");
    ok &= check(comp, "coulomb_friction_N", p->coulomb_friction_N, 0.0, 1e6, false, "N");
    ok &= check(comp, "friction_velocity_mps", p->friction_velocity_mps, 0.0, 1.0, true, "m/s");
    ok &= check(comp, "motor_torque_cont_Nm", p->motor_torque_cont_Nm, 0.0, 1e5, true, "N.m");
    ok &= check(comp, "motor_torque_peak_Nm", p->motor_torque_peak_Nm, p->motor_torque_cont_Nm, 1e5, false, "N.m");
    ok &= check(comp, "motor_speed_max_radps", p->motor_speed_max_radps, 0.0, 1e5, true, "rad/s");
    ok &= check(comp, "drive_efficiency", p->drive_efficiency, 0.0, 1.0, true, "1");
    ok &= check(comp, "acceleration_feedforward", p->acceleration_feedforward, 0.0, 1.5, false, "1");
    ok &= check(comp, "reference_filter_hz", p->reference_filter_hz, 0.0, 1e4, true, "Hz");
    /* the drives sample at 4 kHz: a velocity loop up to 250 Hz (w dt <= 0.4) stays well damped */
    ok &= check(comp, "velocity_loop_bandwidth_hz", p->velocity_loop_bandwidth_hz, 0.0, 250.0, true, "Hz");
    ok &= check(comp, "position_loop_bandwidth_hz", p->position_loop_bandwidth_hz, 0.0,
                p->velocity_loop_bandwidth_hz, true, "Hz");
    ok &= check(comp, "velocity_loop_integral_hz", p->velocity_loop_integral_hz, 0.0,
                p->velocity_loop_bandwidth_hz, true, "Hz");
    ok &= check(comp, "current_loop_bandwidth_hz", p->current_loop_bandwidth_hz, 0.0, 1e5, true, "Hz");
    ok &= check(comp, "tuning_payload_mass_kg", p->tuning_payload_mass_kg, 0.0, 1e5, false, "kg");
    ok &= check(comp, "thermal_time_constant_s", p->thermal_time_constant_s, 0.0, 1e6, true, "s");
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
    if (p->model == SP_MODEL_RIGID_BODY && rigid_initialize(comp) != OK) return Error;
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
    if (comp->d.v.model == SP_MODEL_RIGID_BODY) {
        Status s = rigid_step(comp, h_s);
        write_outputs(comp);
        return s;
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
