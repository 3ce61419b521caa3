/* config.h -- pose-setpoint platform test FMU: our Stewart equations behind a 6-DOF pose input. */
#ifndef POSE_PLATFORM_CONFIG_H
#define POSE_PLATFORM_CONFIG_H

#include "stewart_core.h"

#define MODEL_IDENTIFIER pose_platform
#define INSTANTIATION_TOKEN "{8c26b1f2-fde8-4777-9ec9-e8405c81ad6e}"

typedef struct {
    CoreInstance core;
} Internal;

#endif
