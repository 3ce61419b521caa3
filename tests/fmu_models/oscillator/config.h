/* config.h -- oscillator: identifier, token and internal states (plain old data). */
#ifndef OSCILLATOR_CONFIG_H
#define OSCILLATOR_CONFIG_H

#define MODEL_IDENTIFIER oscillator
#define INSTANTIATION_TOKEN "{3b1f6a52-7c1e-4d0a-9e55-0b9c2f8e7a11}"

/* Internal sub-step bound: RK4 with h_int <= 0.5 ms keeps 1 ms and 10 ms steps accurate. */
#define OSC_MAX_SUBSTEP_S 0.5e-3

typedef struct {
    double x_m;     /* position */
    double v_mps;   /* velocity */
} Internal;

#endif
