/* model.c -- vehicle FMU equations: nonlinear single-track model (see readme.md).
 *
 * Axes: x forward, y right, z down. Frames: I inertial; C chassis (road plane, heading psi);
 * E sprung mass = driver's body axes (C rotated by the suspension roll phi and pitch theta).
 * Rotation matrices are coordinate transforms as in the thesis (eq. 2.15): v_E = Rx(phi) Ry(theta) v_C,
 * R_CI = Rx(bank) Ry(grade) Rz(psi).
 */
#include <math.h>
#include <string.h>

#include "model.h"

#define BRAKE_REG_SPEED_MPS 0.5  /* brake/rolling-resistance torque is linear in wheel speed below this */
#define PI 3.14159265358979323846

/* Everything a derivative evaluation computes besides the derivatives (outputs, checks). */
typedef struct {
    double delta, kappa_f, kappa_r, alpha_f, alpha_r;
    double fx_f, fy_f, fx_r, fy_r, fz_f, fz_r;
    double ax, ay;                 /* CoG acceleration, chassis axes */
    double zdd, phidd, thetadd, rdot;
    double gc[3];                  /* gravity in chassis axes */
    double ap[3];                  /* acceleration of the suspension pivot, chassis axes */
    double tau_x, tau_y;           /* inertial + gravity moments on the sprung mass about the pivot */
    double fx_spec;                /* longitudinal specific force at the CoG (load transfer) */
} Aux;

static double clamp(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* Pure-slip magic formula, normalised: sin(C atan(Bx - E (Bx - atan Bx))). */
static double magic(double B, double C, double E, double x)
{
    const double bx = B * x;
    return sin(C * atan(bx - E * (bx - atan(bx))));
}

/* Slip at the peak of the normalised magic formula (C > 1): solve (1-E) u + E atan(u) = tan(pi/2C)
 * for u = B x by bisection (the left side increases with u for E < 1). */
static double magic_peak(double B, double C, double E)
{
    const double target = tan(PI / (2.0 * C));
    double lo = 0.0, hi = 1.0;
    while ((1.0 - E) * hi + E * atan(hi) < target && hi < 1e6) hi *= 2.0;
    for (int i = 0; i < 200; ++i) {
        const double mid = 0.5 * (lo + hi);
        if ((1.0 - E) * mid + E * atan(mid) < target) lo = mid; else hi = mid;
    }
    return 0.5 * (lo + hi) / B;
}

/* Combined-slip axle forces (wheel frame) by normalised slip: s = |(kappa/kappa_p, alpha/alpha_p)|,
 * Fx = D (sx/s) MFx(s kappa_p), Fy = D (sy/s) MFy(s alpha_p), D = mu Fz. Pure slip is the magic
 * formula itself; combined forces stay inside the friction circle |F| <= D. */
static void tyre(const Variables *v, double kappa, double alpha, double fz, double kp, double ap,
                 double by, double *fx, double *fy)
{
    const double d = v->friction_coefficient * fz;
    const double sx = kappa / kp, sy = alpha / ap;
    const double s = sqrt(sx * sx + sy * sy);
    if (s < 1e-12) {  /* linear limit (exactly 0 at zero slip) */
        *fx = d * v->tyre_longitudinal_B * v->tyre_longitudinal_C * kappa;
        *fy = d * by * v->tyre_lateral_C * alpha;
        return;
    }
    *fx = d * (sx / s) * magic(v->tyre_longitudinal_B, v->tyre_longitudinal_C, v->tyre_longitudinal_E, s * kp);
    *fy = d * (sy / s) * magic(by, v->tyre_lateral_C, v->tyre_lateral_E, s * ap);
}

/* ABS: fraction of the commanded brake torque kept at slip ratio kappa and speed vx. */
static double abs_factor(const Variables *v, double kappa, double vx)
{
    const double active = clamp(vx - v->abs_speed_min_mps, 0.0, 1.0);
    const double e = clamp((-kappa - v->abs_slip_ratio) / v->abs_slip_band, 0.0, 1.0);
    const double cut = e * e * (3.0 - 2.0 * e);  /* smoothstep */
    return 1.0 - active * cut;
}

/* Rotation R_EC = Rx(phi) Ry(theta) (coordinate transform chassis -> sprung mass). */
static void rot_ec(double phi, double theta, double R[3][3])
{
    const double cf = cos(phi), sf = sin(phi), ct = cos(theta), st = sin(theta);
    R[0][0] = ct;       R[0][1] = 0.0; R[0][2] = -st;
    R[1][0] = sf * st;  R[1][1] = cf;  R[1][2] = sf * ct;
    R[2][0] = cf * st;  R[2][1] = -sf; R[2][2] = cf * ct;
}

static void mat_vec(const double R[3][3], const double a[3], double out[3])
{
    for (int i = 0; i < 3; ++i) out[i] = R[i][0] * a[0] + R[i][1] * a[1] + R[i][2] * a[2];
}

static void mat_t_vec(const double R[3][3], const double a[3], double out[3])
{
    for (int i = 0; i < 3; ++i) out[i] = R[0][i] * a[0] + R[1][i] * a[1] + R[2][i] * a[2];
}

static void cross(const double a[3], const double b[3], double out[3])
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

static double sat_unit(double x) { return clamp(x, -1.0, 1.0); }

/* State derivatives xd (may be NULL) and auxiliary quantities at state x with the current inputs. */
static void derivatives(const ModelInstance *comp, const double *x, double *xd, Aux *a)
{
    const Variables *v = &comp->d.v;
    const Internal *in = &comp->d.x;
    const double m = v->mass_kg, g = v->gravity_mps2, R = v->wheel_radius_m;
    const double lf = v->cog_to_front_axle_m, lr = v->cog_to_rear_axle_m, L = lf + lr;
    const double ms = v->sprung_mass_fraction * m, hs = v->suspension_arm_m;
    const double vmin = v->slip_speed_min_mps;
    const double throttle = clamp(v->throttle, 0.0, 1.0), brake = clamp(v->brake, 0.0, 1.0);

    const double vx = x[X_VX], vy = x[X_VY], r = x[X_R], psi = x[X_PSI];
    const double wf = x[X_WF], wr = x[X_WR];
    const double phi = x[X_PHI], phid = x[X_PHID], theta = x[X_THETA], thetad = x[X_THETAD];
    const double zh = x[X_ZH], zhd = x[X_ZHD], fxl = x[X_FXL];

    /* gravity in chassis axes: Rx(bank) Ry(grade) (0, 0, g) */
    const double cg = cos(v->road_grade_rad), sg = sin(v->road_grade_rad);
    const double cb = cos(v->road_bank_rad), sb = sin(v->road_bank_rad);
    a->gc[0] = -g * sg;
    a->gc[1] = g * cg * sb;
    a->gc[2] = g * cg * cb;

    /* normal loads with lagged longitudinal load transfer */
    a->fz_f = fmax(0.0, m * (a->gc[2] * lr - v->cog_height_m * fxl) / L);
    a->fz_r = fmax(0.0, m * (a->gc[2] * lf + v->cog_height_m * fxl) / L);

    /* wheel kinematics and slips */
    const double delta = v->steering_wheel_angle_rad / v->steering_ratio;
    const double cd = cos(delta), sd = sin(delta);
    const double vyf = vy + lf * r, vyr = vy - lr * r;
    const double vxwf = vx * cd + vyf * sd, vywf = -vx * sd + vyf * cd;
    const double vxwr = vx, vywr = vyr;
    const double df = fmax(fabs(vxwf), vmin), dr = fmax(fabs(vxwr), vmin);
    a->delta = delta;
    a->kappa_f = (wf * R - vxwf) / df;
    a->kappa_r = (wr * R - vxwr) / dr;
    a->alpha_f = -atan(vywf / df);
    a->alpha_r = -atan(vywr / dr);

    tyre(v, a->kappa_f, a->alpha_f, a->fz_f, in->kappa_peak, in->alpha_peak_front,
         v->tyre_lateral_B_front, &a->fx_f, &a->fy_f);
    tyre(v, a->kappa_r, a->alpha_r, a->fz_r, in->kappa_peak, in->alpha_peak_rear,
         v->tyre_lateral_B_rear, &a->fx_r, &a->fy_r);

    /* drive line: power-limited torque map, split front/rear */
    const double split = v->drive_split_front;
    const double w_drive = split * fabs(wf) + (1.0 - split) * fabs(wr);
    const double p_wheel = v->driveline_efficiency * v->engine_max_power_W;
    const double t_avail = fmin(v->max_drive_torque_Nm, p_wheel / fmax(w_drive, 1e-6));
    const double t_drive = throttle * t_avail;
    /* brakes with ABS, rolling resistance; both oppose wheel rotation */
    const double w_reg = BRAKE_REG_SPEED_MPS / R;
    const double tb_f = brake * v->max_brake_torque_Nm * v->brake_split_front * abs_factor(v, a->kappa_f, vx);
    const double tb_r = brake * v->max_brake_torque_Nm * (1.0 - v->brake_split_front) * abs_factor(v, a->kappa_r, vx);
    const double crr = v->rolling_resistance_coefficient;
    const double tres_f = (tb_f + crr * a->fz_f * R) * sat_unit(wf / w_reg);
    const double tres_r = (tb_r + crr * a->fz_r * R) * sat_unit(wr / w_reg);
    const double iw = 2.0 * v->wheel_inertia_kgm2;

    /* planar chassis dynamics at the CoG */
    const double drag = 0.5 * v->air_density_kgpm3 * v->drag_area_m2 * vx * fabs(vx);
    const double fxf_b = a->fx_f * cd - a->fy_f * sd, fyf_b = a->fx_f * sd + a->fy_f * cd;
    const double fx_b = fxf_b + a->fx_r - drag;
    const double fy_b = fyf_b + a->fy_r;
    a->fx_spec = fx_b / m;
    a->ax = fx_b / m + a->gc[0];
    a->ay = fy_b / m + a->gc[1];
    a->rdot = (lf * fyf_b - lr * a->fy_r) / v->yaw_inertia_kgm2;

    /* sprung mass: heave, then roll and pitch about the pivot hs below the CoG */
    a->zdd = (a->gc[2] - g) - (v->heave_stiffness_Npm * zh + v->heave_damping_Nspm * zhd) / ms;
    a->ap[0] = a->ax; a->ap[1] = a->ay; a->ap[2] = a->zdd;
    double Rec[3][3], rho_e[3] = {0.0, 0.0, -hs}, rho_c[3], fapp[3], tau[3];
    rot_ec(phi, theta, Rec);
    mat_t_vec(Rec, rho_e, rho_c);
    for (int i = 0; i < 3; ++i) fapp[i] = -ms * (a->ap[i] - a->gc[i]);  /* -m_s f_P */
    cross(rho_c, fapp, tau);
    a->tau_x = tau[0];
    a->tau_y = tau[1];
    a->phidd = (tau[0] - v->roll_stiffness_Nmprad * phi - v->roll_damping_Nmsprad * phid)
               / (v->roll_inertia_kgm2 + ms * hs * hs);
    a->thetadd = (tau[1] - v->pitch_stiffness_Nmprad * theta - v->pitch_damping_Nmsprad * thetad)
                 / (v->pitch_inertia_kgm2 + ms * hs * hs);

    if (xd) {
        xd[X_VX] = a->ax + r * vy;
        xd[X_VY] = a->ay - r * vx;
        xd[X_R] = a->rdot;
        xd[X_PSI] = r;
        xd[X_X] = vx * cos(psi) - vy * sin(psi);
        xd[X_Y] = vx * sin(psi) + vy * cos(psi);
        xd[X_WF] = (split * t_drive - tres_f - R * a->fx_f) / iw;
        xd[X_WR] = ((1.0 - split) * t_drive - tres_r - R * a->fx_r) / iw;
        xd[X_PHI] = phid;
        xd[X_PHID] = a->phidd;
        xd[X_THETA] = thetad;
        xd[X_THETAD] = a->thetadd;
        xd[X_ZH] = zhd;
        xd[X_ZHD] = a->zdd;
        xd[X_FXL] = (a->fx_spec - fxl) / v->load_transfer_time_constant_s;
    }
}

/* ---- outputs -------------------------------------------------------------------------------- */

static void set_outputs(ModelInstance *comp, const Aux *a)
{
    Variables *v = &comp->d.v;
    const double *x = comp->d.x.x;
    const double phi = x[X_PHI], phid = x[X_PHID], theta = x[X_THETA], thetad = x[X_THETAD];
    const double r = x[X_R], psi = x[X_PSI];
    const double phidd = a->phidd, thetadd = a->thetadd, rd = a->rdot;
    const double cf = cos(phi), sf = sin(phi), ct = cos(theta), st = sin(theta);

    /* angular velocity of E: w = Rx(phi)[Ry(theta)(0,0,r) + (0,thetad,0)] + (phid,0,0), and its
     * time derivative (components in E; the inertial and E-frame derivatives coincide). */
    const double w[3] = {phid - st * r, cf * thetad + sf * ct * r, -sf * thetad + cf * ct * r};
    const double wd[3] = {
        phidd - ct * thetad * r - st * rd,
        -sf * phid * thetad + cf * thetadd + cf * phid * ct * r - sf * st * thetad * r + sf * ct * rd,
        -cf * phid * thetad - sf * thetadd - sf * phid * ct * r - cf * st * thetad * r + cf * ct * rd};

    /* head: rho = head position relative to the pivot, E axes */
    const double rho[3] = {v->head_x_m, v->head_y_m, v->head_z_m - v->suspension_arm_m};
    double Rec[3][3], a_e[3], g_e[3], t1[3], t2[3], t3[3];
    rot_ec(phi, theta, Rec);
    mat_vec(Rec, a->ap, a_e);
    mat_vec(Rec, a->gc, g_e);
    cross(wd, rho, t1);
    cross(w, rho, t2);
    cross(w, t2, t3);
    v->head_specific_force_x_mps2 = a_e[0] + t1[0] + t3[0] - g_e[0];
    v->head_specific_force_y_mps2 = a_e[1] + t1[1] + t3[1] - g_e[1];
    v->head_specific_force_z_mps2 = a_e[2] + t1[2] + t3[2] - g_e[2];
    v->head_angular_velocity_x_radps = w[0];
    v->head_angular_velocity_y_radps = w[1];
    v->head_angular_velocity_z_radps = w[2];

    /* Euler angles of R_EI = Rx(phi) Ry(theta) Rx(bank) Ry(grade) Rz(psi) */
    double Rb[3][3], M[3][3];
    const double cgr = cos(v->road_grade_rad), sgr = sin(v->road_grade_rad);
    const double cba = cos(v->road_bank_rad), sba = sin(v->road_bank_rad);
    Rb[0][0] = cgr;       Rb[0][1] = 0.0;  Rb[0][2] = -sgr;
    Rb[1][0] = sba * sgr; Rb[1][1] = cba;  Rb[1][2] = sba * cgr;
    Rb[2][0] = cba * sgr; Rb[2][1] = -sba; Rb[2][2] = cba * cgr;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            M[i][j] = Rec[i][0] * Rb[0][j] + Rec[i][1] * Rb[1][j] + Rec[i][2] * Rb[2][j];
    const double cp = cos(psi), sp = sin(psi);
    const double r00 = M[0][0] * cp - M[0][1] * sp, r01 = M[0][0] * sp + M[0][1] * cp;
    v->roll_rad = atan2(M[1][2], M[2][2]);
    v->pitch_rad = -asin(clamp(M[0][2], -1.0, 1.0));
    v->yaw_rad = psi + remainder(atan2(r01, r00) - psi, 2.0 * PI);

    v->vel_x_mps = x[X_VX];
    v->vel_y_mps = x[X_VY];
    v->speed_mps = sqrt(x[X_VX] * x[X_VX] + x[X_VY] * x[X_VY]);
    v->accel_x_mps2 = a->ax;
    v->accel_y_mps2 = a->ay;
    v->yaw_rate_radps = r;
    v->pos_x_m = x[X_X];
    v->pos_y_m = x[X_Y];
    v->heave_m = x[X_ZH];
    v->road_wheel_angle_rad = a->delta;
    v->slip_angle_front_rad = a->alpha_f;
    v->slip_angle_rear_rad = a->alpha_r;
    v->slip_ratio_front = a->kappa_f;
    v->slip_ratio_rear = a->kappa_r;
    v->tyre_force_x_front_N = a->fx_f;
    v->tyre_force_x_rear_N = a->fx_r;
    v->tyre_force_y_front_N = a->fy_f;
    v->tyre_force_y_rear_N = a->fy_r;
    v->wheel_speed_front_radps = x[X_WF];
    v->wheel_speed_rear_radps = x[X_WR];
    v->tyre_load_front_N = a->fz_f;
    v->tyre_load_rear_N = a->fz_r;
}

/* ---- checks ----------------------------------------------------------------------------------- */

static bool check(ModelInstance *comp, const char *name, double value, double lo, double hi, const char *unit)
{
    if (!isfinite(value) || value < lo || value > hi) {
        logError(comp, "parameter %s: expected a value in [%g, %g] %s, found %g", name, lo, hi, unit, value);
        return false;
    }
    return true;
}

static bool check_inputs(ModelInstance *comp)
{
    const Variables *v = &comp->d.v;
    const struct { const char *name; double value; } in[] = {
        {"steering_wheel_angle_rad", v->steering_wheel_angle_rad}, {"throttle", v->throttle},
        {"brake", v->brake}, {"road_grade_rad", v->road_grade_rad}, {"road_bank_rad", v->road_bank_rad}};
    for (size_t i = 0; i < sizeof in / sizeof in[0]; ++i) {
        if (!isfinite(in[i].value)) {
            logError(comp, "input %s: expected a finite number, found %g", in[i].name, in[i].value);
            return false;
        }
    }
    return true;
}

static void compute_peaks(ModelInstance *comp)
{
    const Variables *v = &comp->d.v;
    Internal *in = &comp->d.x;
    in->kappa_peak = magic_peak(v->tyre_longitudinal_B, v->tyre_longitudinal_C, v->tyre_longitudinal_E);
    in->alpha_peak_front = magic_peak(v->tyre_lateral_B_front, v->tyre_lateral_C, v->tyre_lateral_E);
    in->alpha_peak_rear = magic_peak(v->tyre_lateral_B_rear, v->tyre_lateral_C, v->tyre_lateral_E);
}

#define CHECK(name, lo, hi, unit) ok = check(comp, #name, v->name, lo, hi, unit) && ok

Status model_initialize(ModelInstance *comp)
{
    const Variables *v = &comp->d.v;
    bool ok = true;
    CHECK(mass_kg, 500.0, 10000.0, "kg");
    CHECK(yaw_inertia_kgm2, 100.0, 50000.0, "kg.m2");
    CHECK(cog_to_front_axle_m, 0.3, 4.0, "m");
    CHECK(cog_to_rear_axle_m, 0.3, 4.0, "m");
    CHECK(cog_height_m, 0.1, 2.0, "m");
    CHECK(friction_coefficient, 0.05, 2.0, "1");
    CHECK(steering_ratio, 5.0, 40.0, "1");
    CHECK(initial_speed_mps, 0.0, 80.0, "m/s");
    CHECK(head_x_m, -5.0, 5.0, "m");
    CHECK(head_y_m, -3.0, 3.0, "m");
    CHECK(head_z_m, -3.0, 3.0, "m");
    CHECK(wheel_radius_m, 0.1, 1.0, "m");
    CHECK(wheel_inertia_kgm2, 0.05, 50.0, "kg.m2");
    CHECK(tyre_lateral_B_front, 0.5, 50.0, "1/rad");
    CHECK(tyre_lateral_B_rear, 0.5, 50.0, "1/rad");
    CHECK(tyre_lateral_C, 1.05, 1.9, "1");
    CHECK(tyre_lateral_E, -5.0, 0.9, "1");
    CHECK(tyre_longitudinal_B, 0.5, 50.0, "1");
    CHECK(tyre_longitudinal_C, 1.05, 1.9, "1");
    CHECK(tyre_longitudinal_E, -5.0, 0.9, "1");
    CHECK(slip_speed_min_mps, 0.2, 10.0, "m/s");
    CHECK(engine_max_power_W, 1000.0, 2e6, "W");
    CHECK(driveline_efficiency, 0.3, 1.0, "1");
    CHECK(max_drive_torque_Nm, 10.0, 50000.0, "N.m");
    CHECK(drive_split_front, 0.0, 1.0, "1");
    CHECK(max_brake_torque_Nm, 10.0, 100000.0, "N.m");
    CHECK(brake_split_front, 0.0, 1.0, "1");
    CHECK(abs_slip_ratio, 0.01, 1.0, "1");
    CHECK(abs_slip_band, 0.005, 1.0, "1");
    CHECK(abs_speed_min_mps, 0.0, 20.0, "m/s");
    CHECK(rolling_resistance_coefficient, 0.0, 0.1, "1");
    CHECK(drag_area_m2, 0.0, 10.0, "m2");
    CHECK(air_density_kgpm3, 0.5, 1.5, "kg/m3");
    CHECK(sprung_mass_fraction, 0.5, 1.0, "1");
    CHECK(suspension_arm_m, 0.0, 2.0, "m");
    CHECK(roll_inertia_kgm2, 10.0, 20000.0, "kg.m2");
    CHECK(pitch_inertia_kgm2, 10.0, 50000.0, "kg.m2");
    CHECK(roll_stiffness_Nmprad, 1000.0, 2e6, "N.m/rad");
    CHECK(roll_damping_Nmsprad, 0.0, 5e5, "N.m.s/rad");
    CHECK(pitch_stiffness_Nmprad, 1000.0, 5e6, "N.m/rad");
    CHECK(pitch_damping_Nmsprad, 0.0, 1e6, "N.m.s/rad");
    CHECK(heave_stiffness_Npm, 1000.0, 5e6, "N/m");
    CHECK(heave_damping_Nspm, 0.0, 5e5, "N.s/m");
    CHECK(load_transfer_time_constant_s, 0.001, 1.0, "s");
    CHECK(max_internal_step_s, 1e-5, 5e-4, "s");
    CHECK(gravity_mps2, 9.0, 10.0, "m/s2");
    if (!ok) return Error;
    const double ms = v->sprung_mass_fraction * v->mass_kg, hs = v->suspension_arm_m;
    if (ms * v->gravity_mps2 * hs >= 0.5 * v->roll_stiffness_Nmprad) {
        logError(comp, "parameter roll_stiffness_Nmprad: expected > 2 * sprung mass * g * suspension_arm_m"
                 " = %g N.m/rad (else the body rolls over), found %g", 2.0 * ms * v->gravity_mps2 * hs,
                 v->roll_stiffness_Nmprad);
        return Error;
    }
    if (ms * v->gravity_mps2 * hs >= 0.5 * v->pitch_stiffness_Nmprad) {
        logError(comp, "parameter pitch_stiffness_Nmprad: expected > 2 * sprung mass * g * suspension_arm_m"
                 " = %g N.m/rad, found %g", 2.0 * ms * v->gravity_mps2 * hs, v->pitch_stiffness_Nmprad);
        return Error;
    }
    if (!check_inputs(comp)) return Error;

    Internal *in = &comp->d.x;
    memset(in, 0, sizeof *in);
    compute_peaks(comp);
    in->x[X_VX] = v->initial_speed_mps;
    in->x[X_WF] = in->x[X_WR] = v->initial_speed_mps / v->wheel_radius_m;

    /* consistent start: load transfer and suspension at their static equilibrium for the initial
     * inputs (fixed point; the contraction factor is about m_s g h / K < 0.1) */
    Aux a;
    for (int i = 0; i < 60; ++i) {
        derivatives(comp, in->x, NULL, &a);
        in->x[X_FXL] = a.fx_spec;
        in->x[X_ZH] = ms * (a.gc[2] - v->gravity_mps2) / v->heave_stiffness_Npm;
        in->x[X_PHI] = a.tau_x / v->roll_stiffness_Nmprad;
        in->x[X_THETA] = a.tau_y / v->pitch_stiffness_Nmprad;
    }
    return model_update_outputs(comp);
}

Status model_do_step(ModelInstance *comp, double h_s)
{
    if (!check_inputs(comp)) return Error;
    const double hmax = comp->d.v.max_internal_step_s;
    int n = (int)ceil(h_s / hmax - 1e-9);
    if (n < 1) n = 1;
    const double hs = h_s / n;
    double *x = comp->d.x.x;
    double k1[X_N], k2[X_N], k3[X_N], k4[X_N], xt[X_N];
    Aux a;
    for (int s = 0; s < n; ++s) {
        derivatives(comp, x, k1, &a);
        for (int i = 0; i < X_N; ++i) xt[i] = x[i] + 0.5 * hs * k1[i];
        derivatives(comp, xt, k2, &a);
        for (int i = 0; i < X_N; ++i) xt[i] = x[i] + 0.5 * hs * k2[i];
        derivatives(comp, xt, k3, &a);
        for (int i = 0; i < X_N; ++i) xt[i] = x[i] + hs * k3[i];
        derivatives(comp, xt, k4, &a);
        for (int i = 0; i < X_N; ++i) x[i] += hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    for (int i = 0; i < X_N; ++i) {
        if (!isfinite(x[i])) {
            logError(comp, "state %d became non-finite at t = %g s", i, comp->d.time_s + h_s);
            return Error;
        }
    }
    return model_update_outputs(comp);
}

Status model_update_outputs(ModelInstance *comp)
{
    Aux a;
    if (!(comp->d.x.kappa_peak > 0.0)) compute_peaks(comp);  /* before initialisation */
    derivatives(comp, comp->d.x.x, NULL, &a);
    set_outputs(comp, &a);
    return OK;
}
