/* config.h -- Stewart-platform FMU: identifier, token and the model's private state (plain old
 * data, so an FMU state is a byte copy). Equations and conventions: readme.md. */
#ifndef STEWART_PLATFORM_CONFIG_H
#define STEWART_PLATFORM_CONFIG_H

#define MODEL_IDENTIFIER stewart_platform
#define INSTANTIATION_TOKEN "{5b0d7e52-3c1a-4f6e-9a8b-2e4c6d1f7a90}"

/* Largest internal (sub-)step, s: a communication step h is split into n = ceil(h / SP_DT_MAX_S)
 * equal sub-steps, so 1 ms and 10 ms steps both run at 0.25 ms. */
#define SP_DT_MAX_S 0.00025
/* Forward kinematics: converged when every leg-length residual is <= SP_FK_TOL_M. */
#define SP_FK_TOL_M 1e-12
#define SP_FK_MAX_ITER 50
/* A sub-step's FK solution farther than this (m or rad, any DOF) from the last pose is rejected
 * as a jump through a singularity into another assembly mode (pose held, flag 8). */
#define SP_FK_MAX_JUMP 0.02

/* limit_flags bits */
#define SP_FLAG_STROKE 1
#define SP_FLAG_VELOCITY 2
#define SP_FLAG_ACCELERATION 4
#define SP_FLAG_FK 8

typedef struct {
    /* geometry derived from the parameters at initialisation */
    double base_m[6][3];      /* base joint i in I */
    double plat_m[6][3];      /* platform joint i in S */
    /* leg servo states */
    double len_m[6];
    double vel_mps[6];
    double acc_mps2[6];       /* acceleration of the last sub-step */
    /* pose and its derivatives: x, y, z (m, I axes), roll, pitch, yaw (rad) */
    double pose[6];
    double pose_rate[6];
    double pose_acc[6];
    int flags;                /* limit_flags of the last step */
    int fk_iterations;        /* max Newton iterations in a sub-step of the last step */
    int held;                 /* 1 while forward kinematics fails and the pose is held */
} Internal;

#endif /* STEWART_PLATFORM_CONFIG_H */
