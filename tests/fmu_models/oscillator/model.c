/* model.c -- damped mass-spring oscillator m*x'' + c*x' + k*x = F, integrated with RK4. */
#include <math.h>

#include "model.h"

static double force(const Variables *v) { return v->force_enabled ? v->force_n : 0.0; }

static double accel(const Variables *v, double x, double xd)
{
    return (force(v) - v->damping_ns_per_m * xd - v->stiffness_n_per_m * x) / v->mass_kg;
}

static void outputs(ModelInstance *comp)
{
    Variables *v = &comp->d.v;
    v->position_m = comp->d.x.x_m;
    v->velocity_mps = comp->d.x.v_mps;
    v->acceleration_mps2 = accel(v, comp->d.x.x_m, comp->d.x.v_mps);
}

Status model_initialize(ModelInstance *comp)
{
    Variables *v = &comp->d.v;
    if (!(v->mass_kg > 0.0)) {
        logError(comp, "mass_kg must be > 0 kg, found %g", v->mass_kg);
        return Error;
    }
    if (!(v->stiffness_n_per_m >= 0.0) || !(v->damping_ns_per_m >= 0.0)) {
        logError(comp, "stiffness_n_per_m and damping_ns_per_m must be >= 0, found %g and %g",
                 v->stiffness_n_per_m, v->damping_ns_per_m);
        return Error;
    }
    comp->d.x.x_m = v->x0_m;
    comp->d.x.v_mps = v->v0_mps;
    v->rk4_steps = 0;
    outputs(comp);
    return OK;
}

Status model_do_step(ModelInstance *comp, double h_s)
{
    Variables *v = &comp->d.v;
    Internal *s = &comp->d.x;
    int n = (int)ceil(h_s / OSC_MAX_SUBSTEP_S - 1e-9);
    double dt;
    if (!isfinite(v->force_n)) {
        logError(comp, "force_n is not finite (%g)", v->force_n);
        return Error;
    }
    if (n < 1) n = 1;
    dt = h_s / n;
    for (int i = 0; i < n; ++i) {
        double x = s->x_m, xd = s->v_mps;
        double k1x = xd, k1v = accel(v, x, xd);
        double k2x = xd + 0.5 * dt * k1v, k2v = accel(v, x + 0.5 * dt * k1x, k2x);
        double k3x = xd + 0.5 * dt * k2v, k3v = accel(v, x + 0.5 * dt * k2x, k3x);
        double k4x = xd + dt * k3v, k4v = accel(v, x + dt * k3x, k4x);
        s->x_m = x + dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
        s->v_mps = xd + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
    }
    v->rk4_steps += n;
    outputs(comp);
    return OK;
}

Status model_update_outputs(ModelInstance *comp)
{
    outputs(comp);
    return OK;
}
