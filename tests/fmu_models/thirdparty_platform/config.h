/* config.h -- "third-party" platform test FMU: our Stewart equations behind another interface
 * (readme.md). The core (stewart_core.h) is this model's private state. */
#ifndef THIRDPARTY_PLATFORM_CONFIG_H
#define THIRDPARTY_PLATFORM_CONFIG_H

#include "stewart_core.h"

#define MODEL_IDENTIFIER thirdparty_platform
#define INSTANTIATION_TOKEN "{36ab9dfc-9e24-4a11-9fa3-9cda2bed034a}"

typedef struct {
    CoreInstance core;
} Internal;

#endif
