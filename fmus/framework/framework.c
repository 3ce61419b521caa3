/* framework.c -- phases, variable access, step checks and FMU state, shared by FMI 2 and 3. */
#define HIL_FRAMEWORK_TABLES  /* variables.h: emit hil_variables[] and variables_set_start_values */
#include "framework.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *phase_name(Phase p)
{
    switch (p) {
    case PhaseInstantiated: return "Instantiated";
    case PhaseInitializationMode: return "InitializationMode";
    case PhaseStepMode: return "StepMode";
    case PhaseTerminated: return "Terminated";
    default: return "Error";
    }
}

static void vlog(ModelInstance *comp, Status status, const char *category, const char *fmt,
                 va_list ap)
{
    char buf[1024];
    if (!comp || !comp->log) return;
    vsnprintf(buf, sizeof buf, fmt, ap);
    /* The FMI 2 logger treats the message as a printf format: never pass a bare '%'. */
    for (char *c = buf; *c; ++c) if (*c == '%') *c = ' ';
    comp->log(comp->env, comp->instanceName, status, category, buf);
}

void logError(ModelInstance *comp, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(comp, Error, "logStatusError", fmt, ap);
    va_end(ap);
}

void logInfo(ModelInstance *comp, const char *fmt, ...)
{
    va_list ap;
    if (!comp || !comp->loggingOn) return;
    va_start(ap, fmt);
    vlog(comp, OK, "logEvents", fmt, ap);
    va_end(ap);
}

ModelInstance *hil_instantiate(const char *instanceName, int fmiVersion, void *env, hil_log_fn log,
                               bool loggingOn)
{
    ModelInstance *comp = (ModelInstance *)calloc(1, sizeof(ModelInstance));
    char *name;
    if (!comp) return NULL;
    if (!instanceName) instanceName = HIL_MODEL_NAME;
    name = (char *)malloc(strlen(instanceName) + 1);
    if (!name) { free(comp); return NULL; }
    strcpy(name, instanceName);
    comp->instanceName = name;
    comp->env = env;
    comp->log = log;
    comp->loggingOn = loggingOn;
    comp->fmiVersion = fmiVersion;
    hil_reset(comp);
    return comp;
}

void hil_free(ModelInstance *comp)
{
    if (!comp) return;
    free((void *)comp->instanceName);
    free(comp);
}

bool hil_allowed(ModelInstance *comp, const char *fn, unsigned mask)
{
    if (!comp) return false;
    if (mask & (1u << comp->phase)) return true;
    logError(comp, "%s: not allowed in phase %s", fn, phase_name(comp->phase));
    return false;
}

Status hil_unsupported(ModelInstance *comp, const char *fn)
{
    logError(comp, "%s: not supported by this FMU (" HIL_MODEL_NAME ")", fn);
    return Error;
}

Status hil_reset(ModelInstance *comp)
{
    memset(&comp->d, 0, sizeof comp->d);
    variables_set_start_values(&comp->d.v);
    comp->startTime_s = 0.0;
    comp->d.time_s = 0.0;
    comp->phase = PhaseInstantiated;
    comp->dirty = true;
    return OK;
}

Status hil_enter_initialization(ModelInstance *comp, double startTime_s)
{
    if (!isfinite(startTime_s)) {
        logError(comp, "EnterInitializationMode: start time must be finite, found %g", startTime_s);
        return Error;
    }
    comp->startTime_s = startTime_s;
    comp->d.time_s = startTime_s;
    comp->phase = PhaseInitializationMode;
    comp->dirty = true;
    return OK;
}

/* All Float64 outputs finite? Log the first that is not. */
static Status check_outputs(ModelInstance *comp, const char *when)
{
    for (size_t i = 0; i < HIL_NUM_VARIABLES; ++i) {
        const HilVariable *var = &hil_variables[i];
        if (var->type == HilFloat64 && var->causality == HilOutput) {
            double x = *(const double *)((const char *)&comp->d.v + var->offset);
            if (!isfinite(x)) {
                logError(comp, "%s: output %s is not finite (%g) at t = %.9g s", when, var->name, x,
                         comp->d.time_s);
                return Error;
            }
        }
    }
    return OK;
}

Status hil_exit_initialization(ModelInstance *comp)
{
    Status s = model_initialize(comp);
    if (s > Warning) { comp->phase = PhaseError; return s; }
    if (check_outputs(comp, "ExitInitializationMode") != OK) { comp->phase = PhaseError; return Error; }
    comp->dirty = false;
    comp->phase = PhaseStepMode;
    return s;
}

Status hil_refresh(ModelInstance *comp, const char *fn)
{
    Status s = OK;
    if (!comp->dirty) return OK;
    if (comp->phase == PhaseInitializationMode) s = model_initialize(comp);
    else if (comp->phase == PhaseStepMode) s = model_update_outputs(comp);
    else return OK;
    if (s > Warning) {
        logError(comp, "%s: computing outputs failed", fn);
        return s;
    }
    comp->dirty = false;
    return s;
}

Status hil_do_step(ModelInstance *comp, double t_s, double h_s)
{
    Status s;
    if (!(h_s > 0.0) || !isfinite(h_s)) {
        logError(comp, "DoStep: communication step size must be > 0 and finite, found %g s", h_s);
        return Error;
    }
    if (!isfinite(t_s)) {
        logError(comp, "DoStep: current communication point must be finite, found %g s", t_s);
        return Error;
    }
    comp->d.time_s = t_s;  /* the master owns time (t = t0 + k*dt); no drift from summing h */
    s = model_do_step(comp, h_s);
    if (s > Warning) {
        logError(comp, "DoStep: model step from t = %.9g s by %g s failed", t_s, h_s);
        if (s >= Error) comp->phase = PhaseError;
        return s;
    }
    comp->d.time_s = t_s + h_s;
    comp->dirty = false;
    if (check_outputs(comp, "DoStep") != OK) { comp->phase = PhaseError; return Error; }
    return s;
}

Status hil_terminate(ModelInstance *comp)
{
    comp->phase = PhaseTerminated;
    return OK;
}

bool hil_is_time(unsigned vr) { return vr == 0; }

static const char *type_name(HilType t)
{
    return t == HilFloat64 ? "Float64" : t == HilInt32 ? "Int32" : "Boolean";
}

const HilVariable *hil_lookup(ModelInstance *comp, const char *fn, unsigned vr, HilType type)
{
    const HilVariable *var;
    if (vr < 1 || vr > HIL_NUM_VARIABLES) {
        logError(comp, "%s: unknown value reference %u", fn, vr);
        return NULL;
    }
    var = &hil_variables[vr - 1];
    if (var->type != type) {
        logError(comp, "%s: variable %s (vr %u) is %s, not %s", fn, var->name, vr,
                 type_name(var->type), type_name(type));
        return NULL;
    }
    return var;
}

const HilVariable *hil_lookup_settable(ModelInstance *comp, const char *fn, unsigned vr, HilType type)
{
    const HilVariable *var;
    if (vr == 0) {
        logError(comp, "%s: time (vr 0) cannot be set", fn);
        return NULL;
    }
    var = hil_lookup(comp, fn, vr, type);
    if (!var) return NULL;
    if (var->causality == HilOutput || var->causality == HilLocal) {
        logError(comp, "%s: %s is an %s and cannot be set", fn, var->name,
                 var->causality == HilOutput ? "output" : "local variable");
        return NULL;
    }
    if (var->causality == HilParameter && var->variability == HilFixed
        && comp->phase != PhaseInstantiated && comp->phase != PhaseInitializationMode) {
        logError(comp, "%s: %s is a fixed parameter and cannot be set after initialization", fn,
                 var->name);
        return NULL;
    }
    return var;
}

Status hil_set_float64(ModelInstance *comp, const char *fn, const HilVariable *var, double value)
{
    if (!isfinite(value)) {
        logError(comp, "%s: %s must be finite, found %g", fn, var->name, value);
        return Error;
    }
    if ((var->has_min && value < var->min) || (var->has_max && value > var->max)) {
        logError(comp, "%s: %s = %g is outside [%g, %g]", fn, var->name, value,
                 var->has_min ? var->min : -INFINITY, var->has_max ? var->max : INFINITY);
        return Error;
    }
    *(double *)((char *)&comp->d.v + var->offset) = value;
    comp->dirty = true;
    return OK;
}

Status hil_set_int32(ModelInstance *comp, const char *fn, const HilVariable *var, int32_t value)
{
    if ((var->has_min && value < var->min) || (var->has_max && value > var->max)) {
        logError(comp, "%s: %s = %ld is outside [%g, %g]", fn, var->name, (long)value,
                 var->has_min ? var->min : -INFINITY, var->has_max ? var->max : INFINITY);
        return Error;
    }
    *(int32_t *)((char *)&comp->d.v + var->offset) = value;
    comp->dirty = true;
    return OK;
}

void hil_set_boolean(ModelInstance *comp, const HilVariable *var, bool value)
{
    *(bool *)((char *)&comp->d.v + var->offset) = value;
    comp->dirty = true;
}

double hil_get_float64(const ModelInstance *comp, const HilVariable *var)
{
    if (!var) return comp->d.time_s;
    return *(const double *)((const char *)&comp->d.v + var->offset);
}

int32_t hil_get_int32(const ModelInstance *comp, const HilVariable *var)
{
    return *(const int32_t *)((const char *)&comp->d.v + var->offset);
}

bool hil_get_boolean(const ModelInstance *comp, const HilVariable *var)
{
    return *(const bool *)((const char *)&comp->d.v + var->offset);
}

/* ---- FMU state: a byte copy of the phase and ModelData ------------------------------------ */

#define STATE_MAGIC "HILSTATE"
#define STATE_HEADER (8 + 8 + 8)  /* magic, sizeof(HilState), token hash */

static uint64_t token_hash(void)
{
    const char *t = HIL_INSTANTIATION_TOKEN;
    uint64_t h = 1469598103934665603ull;  /* FNV-1a */
    while (*t) { h ^= (unsigned char)*t++; h *= 1099511628211ull; }
    return h;
}

HilState *hil_state_get(ModelInstance *comp, HilState *reuse)
{
    HilState *s = reuse ? reuse : (HilState *)malloc(sizeof(HilState));
    if (!s) { logError(comp, "GetFMUState: out of memory"); return NULL; }
    s->phase = comp->phase;
    memcpy(&s->d, &comp->d, sizeof comp->d);
    return s;
}

Status hil_state_set(ModelInstance *comp, const HilState *s)
{
    if (!s) { logError(comp, "SetFMUState: state is NULL"); return Error; }
    comp->phase = s->phase;
    memcpy(&comp->d, &s->d, sizeof comp->d);
    comp->dirty = false;
    return OK;
}

size_t hil_state_serialized_size(void) { return STATE_HEADER + sizeof(HilState); }

void hil_state_serialize(const HilState *s, unsigned char *buf)
{
    uint64_t n = sizeof(HilState), h = token_hash();
    memcpy(buf, STATE_MAGIC, 8);
    memcpy(buf + 8, &n, 8);
    memcpy(buf + 16, &h, 8);
    memcpy(buf + STATE_HEADER, s, sizeof(HilState));
}

HilState *hil_state_deserialize(ModelInstance *comp, const unsigned char *buf, size_t size)
{
    uint64_t n, h;
    HilState *s;
    if (!buf || size != hil_state_serialized_size() || memcmp(buf, STATE_MAGIC, 8) != 0) {
        logError(comp, "DeserializeFMUState: not a state of this FMU (size %lu, expected %lu)",
                 (unsigned long)size, (unsigned long)hil_state_serialized_size());
        return NULL;
    }
    memcpy(&n, buf + 8, 8);
    memcpy(&h, buf + 16, 8);
    if (n != sizeof(HilState) || h != token_hash()) {
        logError(comp, "DeserializeFMUState: state was saved by another FMU or build");
        return NULL;
    }
    s = (HilState *)malloc(sizeof(HilState));
    if (!s) { logError(comp, "DeserializeFMUState: out of memory"); return NULL; }
    memcpy(s, buf + STATE_HEADER, sizeof(HilState));
    if (s->phase == PhaseError) s->phase = PhaseStepMode;
    return s;
}
