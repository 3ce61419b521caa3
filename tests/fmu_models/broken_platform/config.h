/* config.h -- deliberately broken platform test FMU (readme.md): role variables missing or mis-typed. */
#ifndef BROKEN_PLATFORM_CONFIG_H
#define BROKEN_PLATFORM_CONFIG_H

#define MODEL_IDENTIFIER broken_platform
#define INSTANTIATION_TOKEN "{c24714f2-958c-4c87-a659-1c25721f9a10}"

typedef struct {
    int steps;
} Internal;

#endif
