/* model.c -- broken platform test FMU: trivially valid equations (the pose follows nothing). */
#include "model.h"

static void outputs_out(ModelInstance *comp)
{
    Variables *v = &comp->d.v;
    v->pos_x_m = 0.0;
    v->pos_y_m = 0.0;
    v->pos_z_m = false;
    v->roll_rad = 0.0;
    v->pitch_angle_rad = 0.0;
    v->yaw_rad = 0.0;
}

Status model_initialize(ModelInstance *comp)
{
    comp->d.x.steps = 0;
    outputs_out(comp);
    return OK;
}

Status model_do_step(ModelInstance *comp, double h_s)
{
    (void)h_s;
    comp->d.x.steps += 1;
    outputs_out(comp);
    return OK;
}

Status model_update_outputs(ModelInstance *comp)
{
    outputs_out(comp);
    return OK;
}
