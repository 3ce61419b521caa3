/* stewart_embed.h -- embeds fmus/stewart_platform/model.c (as stewart_model.h) as a private "core"
 * model inside a test FMU with another interface: the Stewart equations with our FMU's types
 * redirected to CoreInstance/CoreVariables/CoreInternal (stewart_core.h), errors forwarded to the
 * outer instance's log. Included once by each test platform's model.c, after model.h. */
#ifndef STEWART_EMBED_H
#define STEWART_EMBED_H

#include <stdarg.h>
#include <stdio.h>

static void core_log_error(CoreInstance *c, const char *fmt, ...)
{
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    logError((ModelInstance *)c->outer, "%s", buf);
}

#define ModelInstance CoreInstance
#define Variables CoreVariables
#define Internal CoreInternal
#define logError core_log_error
#define model_initialize core_initialize
#define model_do_step core_do_step
#define model_update_outputs core_update_outputs
#include "stewart_model.h"
#undef ModelInstance
#undef Variables
#undef Internal
#undef logError
#undef model_initialize
#undef model_do_step
#undef model_update_outputs

static CoreInstance *core_of(ModelInstance *comp)
{
    CoreInstance *c = &comp->d.x.core;
    c->outer = comp;
    return c;
}

#endif /* STEWART_EMBED_H */
