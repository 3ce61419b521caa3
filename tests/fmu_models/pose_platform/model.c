/* model.c -- pose-setpoint platform test FMU: pose command -> inverse kinematics (legs_at of
 * fmus/stewart_platform/model.c, included as stewart_model.h) -> leg setpoints -> the Stewart leg
 * servos and forward kinematics -> pose out in mm and degrees. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>

#include "model.h"

#include "stewart_embed.h"

static bool commands_in(ModelInstance *comp, bool initialised)
{
    const Variables *v = &comp->d.v;
    CoreInstance *c = &comp->d.x.core;
    CoreVariables *cv = &c->d.v;
    const double rad = PI / 180.0;
    double pose[6] = {1e-3 * v->cmd_surge_mm, 1e-3 * v->cmd_sway_mm, 1e-3 * v->cmd_heave_mm,
                      rad * v->cmd_roll_deg, rad * v->cmd_pitch_deg, rad * v->cmd_yaw_deg};
    double legv[6][3], len[6], L[3][3];
    double *sp[6] = {&cv->leg1_len_setpoint_m, &cv->leg2_len_setpoint_m, &cv->leg3_len_setpoint_m,
                     &cv->leg4_len_setpoint_m, &cv->leg5_len_setpoint_m, &cv->leg6_len_setpoint_m};
    for (int i = 0; i < 6; ++i) {
        if (!isfinite(pose[i])) {
            logError(comp, "a pose command (cmd_*) is not finite");
            return false;
        }
    }
    if (!initialised) {  /* joint positions are known only after core_initialize */
        for (int i = 0; i < 6; ++i) *sp[i] = 0.5 * (cv->leg_len_min_m + cv->leg_len_max_m);
        return true;
    }
    legs_at(c, pose, legv, len, L);
    for (int i = 0; i < 6; ++i) *sp[i] = len[i];   /* the servo clamps into the stroke */
    return true;
}

static void outputs_out(ModelInstance *comp)
{
    Variables *v = &comp->d.v;
    const CoreVariables *cv = &comp->d.x.core.d.v;
    const double deg = 180.0 / PI;
    v->surge_mm = 1e3 * cv->pos_x_m;
    v->sway_mm = 1e3 * cv->pos_y_m;
    v->heave_mm = 1e3 * cv->pos_z_m;
    v->roll_deg = deg * cv->roll_rad;
    v->pitch_deg = deg * cv->pitch_rad;
    v->yaw_deg = deg * cv->yaw_rad;
}

Status model_initialize(ModelInstance *comp)
{
    CoreInstance *c = core_of(comp);
    Status s;
    core_defaults(&c->d.v);
    if (!commands_in(comp, false)) return Error;
    s = core_initialize(c);
    if (s == OK) outputs_out(comp);
    return s;
}

Status model_do_step(ModelInstance *comp, double h_s)
{
    CoreInstance *c = core_of(comp);
    Status s;
    if (!commands_in(comp, true)) return Error;
    s = core_do_step(c, h_s);
    outputs_out(comp);
    return s;
}

Status model_update_outputs(ModelInstance *comp)
{
    CoreInstance *c = core_of(comp);
    if (comp->phase == PhaseStepMode && !commands_in(comp, true)) return Error;
    core_update_outputs(c);
    outputs_out(comp);
    return OK;
}
