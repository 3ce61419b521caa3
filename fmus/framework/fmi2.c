/* fmi2.c -- FMI 2.0 co-simulation API on top of framework.c. */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "framework.h"

#define COMP ((ModelInstance *)c)

typedef struct {
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
} Fmi2Env;

static void fmi2_log_adapter(void *env, const char *name, Status status, const char *category,
                 const char *message)
{
    Fmi2Env *e = (Fmi2Env *)env;
    if (e && e->logger) e->logger(e->env, name, (fmi2Status)status, category, message);
}

static fmi2Status st(Status s) { return (fmi2Status)s; }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)nCategories; (void)categories;
    if (!c) return fmi2Error;
    COMP->loggingOn = loggingOn ? true : false;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    ModelInstance *comp;
    Fmi2Env tmp = {0};
    (void)fmuResourceLocation; (void)visible;
    if (functions) { tmp.logger = functions->logger; tmp.env = functions->componentEnvironment; }
    if (fmuType != fmi2CoSimulation || !fmuGUID || strcmp(fmuGUID, HIL_INSTANTIATION_TOKEN) != 0) {
        if (tmp.logger)
            tmp.logger(tmp.env, instanceName ? instanceName : "?", fmi2Error, "logStatusError",
                       fmuType != fmi2CoSimulation
                           ? "fmi2Instantiate: " HIL_MODEL_NAME " supports co-simulation only"
                           : "fmi2Instantiate: GUID does not match " HIL_INSTANTIATION_TOKEN);
        return NULL;
    }
    {
        /* The callbacks struct is not ours to keep: copy what we use. */
        Fmi2Env *env = (Fmi2Env *)malloc(sizeof(Fmi2Env));
        if (!env) return NULL;
        *env = tmp;
        comp = hil_instantiate(instanceName, 2, env, fmi2_log_adapter, loggingOn ? true : false);
        if (!comp) { free(env); return NULL; }
    }
    return (fmi2Component)comp;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (!c) return;
    free(COMP->env);
    hil_free(COMP);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!hil_allowed(COMP, "fmi2SetupExperiment", MASK_INSTANTIATED)) return fmi2Error;
    COMP->startTime_s = startTime;
    COMP->d.time_s = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    if (!hil_allowed(COMP, "fmi2EnterInitializationMode", MASK_INSTANTIATED)) return fmi2Error;
    return st(hil_enter_initialization(COMP, COMP->startTime_s));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    if (!hil_allowed(COMP, "fmi2ExitInitializationMode", MASK_INIT)) return fmi2Error;
    return st(hil_exit_initialization(COMP));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    if (!hil_allowed(COMP, "fmi2Terminate", MASK_STEP | MASK_INIT)) return fmi2Error;
    return st(hil_terminate(COMP));
}

fmi2Status fmi2Reset(fmi2Component c)
{
    if (!hil_allowed(COMP, "fmi2Reset", MASK_ANY)) return fmi2Error;
    return st(hil_reset(COMP));
}

#define GET_MASK (MASK_INSTANTIATED | MASK_INIT | MASK_STEP | MASK_TERMINATED | MASK_ERROR)
#define SET_MASK (MASK_INSTANTIATED | MASK_INIT | MASK_STEP)

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    Status s;
    if (!hil_allowed(COMP, "fmi2GetReal", GET_MASK)) return fmi2Error;
    if ((s = hil_refresh(COMP, "fmi2GetReal")) > Warning) return st(s);
    for (size_t i = 0; i < nvr; ++i) {
        const HilVariable *var = NULL;
        if (!hil_is_time(vr[i]) && !(var = hil_lookup(COMP, "fmi2GetReal", vr[i], HilFloat64)))
            return fmi2Error;
        value[i] = hil_get_float64(COMP, var);
    }
    return st(s);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    Status s;
    if (!hil_allowed(COMP, "fmi2GetInteger", GET_MASK)) return fmi2Error;
    if ((s = hil_refresh(COMP, "fmi2GetInteger")) > Warning) return st(s);
    for (size_t i = 0; i < nvr; ++i) {
        const HilVariable *var = hil_lookup(COMP, "fmi2GetInteger", vr[i], HilInt32);
        if (!var) return fmi2Error;
        value[i] = (fmi2Integer)hil_get_int32(COMP, var);
    }
    return st(s);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    Status s;
    if (!hil_allowed(COMP, "fmi2GetBoolean", GET_MASK)) return fmi2Error;
    if ((s = hil_refresh(COMP, "fmi2GetBoolean")) > Warning) return st(s);
    for (size_t i = 0; i < nvr; ++i) {
        const HilVariable *var = hil_lookup(COMP, "fmi2GetBoolean", vr[i], HilBoolean);
        if (!var) return fmi2Error;
        value[i] = hil_get_boolean(COMP, var) ? fmi2True : fmi2False;
    }
    return st(s);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    (void)value;
    if (nvr == 0) return fmi2OK;
    logError(COMP, "fmi2GetString: unknown value reference %u (no String variables)", vr[0]);
    return fmi2Error;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    if (!hil_allowed(COMP, "fmi2SetReal", SET_MASK)) return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) {
        const HilVariable *var = hil_lookup_settable(COMP, "fmi2SetReal", vr[i], HilFloat64);
        if (!var || hil_set_float64(COMP, "fmi2SetReal", var, value[i]) != OK) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    if (!hil_allowed(COMP, "fmi2SetInteger", SET_MASK)) return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) {
        const HilVariable *var = hil_lookup_settable(COMP, "fmi2SetInteger", vr[i], HilInt32);
        if (!var || hil_set_int32(COMP, "fmi2SetInteger", var, (int32_t)value[i]) != OK)
            return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    if (!hil_allowed(COMP, "fmi2SetBoolean", SET_MASK)) return fmi2Error;
    for (size_t i = 0; i < nvr; ++i) {
        const HilVariable *var = hil_lookup_settable(COMP, "fmi2SetBoolean", vr[i], HilBoolean);
        if (!var) return fmi2Error;
        hil_set_boolean(COMP, var, value[i] != fmi2False);
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    (void)value;
    if (nvr == 0) return fmi2OK;
    logError(COMP, "fmi2SetString: unknown value reference %u (no String variables)", vr[0]);
    return fmi2Error;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    HilState *s;
    if (!hil_allowed(COMP, "fmi2GetFMUstate", MASK_ANY)) return fmi2Error;
    s = hil_state_get(COMP, FMUstate ? (HilState *)*FMUstate : NULL);
    if (!s) return fmi2Error;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    if (!hil_allowed(COMP, "fmi2SetFMUstate", MASK_ANY)) return fmi2Error;
    return st(hil_state_set(COMP, (const HilState *)FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    (void)c;
    if (FMUstate) { free(*FMUstate); *FMUstate = NULL; }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    (void)c; (void)FMUstate;
    *size = hil_state_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    if (!FMUstate || size < hil_state_serialized_size()) {
        logError(COMP, "fmi2SerializeFMUstate: buffer of %lu bytes, need %lu", (unsigned long)size,
                 (unsigned long)hil_state_serialized_size());
        return fmi2Error;
    }
    hil_state_serialize((const HilState *)FMUstate, (unsigned char *)serializedState);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    HilState *s = hil_state_deserialize(COMP, (const unsigned char *)serializedState, size);
    if (!s) return fmi2Error;
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown;
    (void)dvUnknown;
    return st(hil_unsupported(COMP, "fmi2GetDirectionalDerivative"));
}

/* ---- Co-simulation ------------------------------------------------------------------------ */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return st(hil_unsupported(COMP, "fmi2SetRealInputDerivatives"));
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return st(hil_unsupported(COMP, "fmi2GetRealOutputDerivatives"));
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!hil_allowed(COMP, "fmi2DoStep", MASK_STEP)) return fmi2Error;
    return st(hil_do_step(COMP, currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c) { return st(hil_unsupported(COMP, "fmi2CancelStep")); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s; (void)value;
    return st(hil_unsupported(COMP, "fmi2GetStatus"));
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    if (s == fmi2LastSuccessfulTime) { *value = COMP->d.time_s; return fmi2OK; }
    return st(hil_unsupported(COMP, "fmi2GetRealStatus"));
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s; (void)value;
    return st(hil_unsupported(COMP, "fmi2GetIntegerStatus"));
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (s == fmi2Terminated) { *value = fmi2False; return fmi2OK; }
    return st(hil_unsupported(COMP, "fmi2GetBooleanStatus"));
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s; (void)value;
    return st(hil_unsupported(COMP, "fmi2GetStringStatus"));
}
