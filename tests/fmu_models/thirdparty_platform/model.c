/* model.c -- "third-party" platform test FMU: fmus/stewart_platform/model.c (included below as
 * stewart_model.h) driven through a vendor-style interface. Conversions (readme.md):
 *   leg_i setpoint [m] = (leg_len_min_m + leg_len_max_m) / 2 + act_i_stroke_mm / 1000
 *   surge/sway_mm = 1000 pos_x/y_m; heave_up_mm = -1000 pos_z_m (z down inside);
 *   roll/pitch/yaw_deg = rad * 180 / pi; fault_word = limit_flags.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>

#include "model.h"

#include "stewart_embed.h"

static bool commands_in(ModelInstance *comp)
{
    const Variables *v = &comp->d.v;
    CoreVariables *cv = &comp->d.x.core.d.v;
    const double cmd[6] = {v->act1_stroke_mm, v->act2_stroke_mm, v->act3_stroke_mm,
                           v->act4_stroke_mm, v->act5_stroke_mm, v->act6_stroke_mm};
    double *sp[6] = {&cv->leg1_len_setpoint_m, &cv->leg2_len_setpoint_m, &cv->leg3_len_setpoint_m,
                     &cv->leg4_len_setpoint_m, &cv->leg5_len_setpoint_m, &cv->leg6_len_setpoint_m};
    const double mid = 0.5 * (cv->leg_len_min_m + cv->leg_len_max_m);
    for (int i = 0; i < 6; ++i) {
        if (!isfinite(cmd[i])) {
            logError(comp, "input act%d_stroke_mm is not finite (%g)", i + 1, cmd[i]);
            return false;
        }
        *sp[i] = mid + 1e-3 * cmd[i];
    }
    return true;
}

static void outputs_out(ModelInstance *comp)
{
    Variables *v = &comp->d.v;
    const CoreVariables *cv = &comp->d.x.core.d.v;
    const double deg = 180.0 / PI;
    v->surge_mm = 1e3 * cv->pos_x_m;
    v->sway_mm = 1e3 * cv->pos_y_m;
    v->heave_up_mm = -1e3 * cv->pos_z_m;
    v->roll_deg = deg * cv->roll_rad;
    v->pitch_deg = deg * cv->pitch_rad;
    v->yaw_deg = deg * cv->yaw_rad;
    v->fault_word = cv->limit_flags;
}

Status model_initialize(ModelInstance *comp)
{
    CoreInstance *c = core_of(comp);
    Status s;
    core_defaults(&c->d.v);
    if (!commands_in(comp)) return Error;
    s = core_initialize(c);
    if (s == OK) outputs_out(comp);
    return s;
}

Status model_do_step(ModelInstance *comp, double h_s)
{
    CoreInstance *c = core_of(comp);
    Status s;
    if (!commands_in(comp)) return Error;
    s = core_do_step(c, h_s);
    outputs_out(comp);
    return s;
}

Status model_update_outputs(ModelInstance *comp)
{
    CoreInstance *c = core_of(comp);
    if (!commands_in(comp)) return Error;
    core_update_outputs(c);
    outputs_out(comp);
    return OK;
}
