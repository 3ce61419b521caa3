/* fmi3.c -- FMI 3.0 co-simulation API on top of framework.c. */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "framework.h"

#define COMP ((ModelInstance *)instance)

typedef struct {
    fmi3LogMessageCallback logger;
    fmi3InstanceEnvironment env;
} Fmi3Env;

static void fmi3_log_adapter(void *env, const char *name, Status status, const char *category,
                             const char *message)
{
    Fmi3Env *e = (Fmi3Env *)env;
    (void)name;
    if (e && e->logger) e->logger(e->env, (fmi3Status)status, category, message);
}

static fmi3Status st(Status s) { return (fmi3Status)s; }

/* Scalars only: every variable has one element, so nValues must equal nValueReferences. */
static bool check_n(ModelInstance *comp, const char *fn, size_t nvr, size_t nValues)
{
    if (nvr == nValues) return true;
    logError(comp, "%s: nValues = %lu but nValueReferences = %lu (all variables are scalars)", fn,
             (unsigned long)nValues, (unsigned long)nvr);
    return false;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    (void)nCategories; (void)categories;
    if (!instance) return fmi3Error;
    COMP->loggingOn = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateModelExchange: " HIL_MODEL_NAME " supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    Fmi3Env *env;
    ModelInstance *comp;
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    if (!instantiationToken || strcmp(instantiationToken, HIL_INSTANTIATION_TOKEN) != 0) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: instantiationToken does not match "
                       HIL_INSTANTIATION_TOKEN);
        return NULL;
    }
    if (eventModeUsed) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: " HIL_MODEL_NAME
                       " has no event mode (hasEventMode = false); pass eventModeUsed = false");
        return NULL;
    }
    env = (Fmi3Env *)malloc(sizeof(Fmi3Env));
    if (!env) return NULL;
    env->logger = logMessage;
    env->env = instanceEnvironment;
    comp = hil_instantiate(instanceName, 3, env, fmi3_log_adapter, loggingOn);
    if (!comp) { free(env); return NULL; }
    return (fmi3Instance)comp;
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn; (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: " HIL_MODEL_NAME
                   " supports co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    if (!instance) return;
    free(COMP->env);
    hil_free(COMP);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (!hil_allowed(COMP, "fmi3EnterInitializationMode", MASK_INSTANTIATED)) return fmi3Error;
    return st(hil_enter_initialization(COMP, startTime));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    if (!hil_allowed(COMP, "fmi3ExitInitializationMode", MASK_INIT)) return fmi3Error;
    return st(hil_exit_initialization(COMP));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    return st(hil_unsupported(COMP, "fmi3EnterEventMode"));
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    if (!hil_allowed(COMP, "fmi3Terminate", MASK_STEP | MASK_INIT)) return fmi3Error;
    return st(hil_terminate(COMP));
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    if (!hil_allowed(COMP, "fmi3Reset", MASK_ANY)) return fmi3Error;
    return st(hil_reset(COMP));
}

#define GET_MASK (MASK_INSTANTIATED | MASK_INIT | MASK_STEP | MASK_TERMINATED | MASK_ERROR)
#define SET_MASK (MASK_INSTANTIATED | MASK_INIT | MASK_STEP)

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    Status s;
    if (!hil_allowed(COMP, "fmi3GetFloat64", GET_MASK)) return fmi3Error;
    if (!check_n(COMP, "fmi3GetFloat64", nValueReferences, nValues)) return fmi3Error;
    if ((s = hil_refresh(COMP, "fmi3GetFloat64")) > Warning) return st(s);
    for (size_t i = 0; i < nValueReferences; ++i) {
        const HilVariable *var = NULL;
        if (!hil_is_time(valueReferences[i])
            && !(var = hil_lookup(COMP, "fmi3GetFloat64", valueReferences[i], HilFloat64)))
            return fmi3Error;
        values[i] = hil_get_float64(COMP, var);
    }
    return st(s);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues)
{
    Status s;
    if (!hil_allowed(COMP, "fmi3GetInt32", GET_MASK)) return fmi3Error;
    if (!check_n(COMP, "fmi3GetInt32", nValueReferences, nValues)) return fmi3Error;
    if ((s = hil_refresh(COMP, "fmi3GetInt32")) > Warning) return st(s);
    for (size_t i = 0; i < nValueReferences; ++i) {
        const HilVariable *var = hil_lookup(COMP, "fmi3GetInt32", valueReferences[i], HilInt32);
        if (!var) return fmi3Error;
        values[i] = hil_get_int32(COMP, var);
    }
    return st(s);
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues)
{
    Status s;
    if (!hil_allowed(COMP, "fmi3GetBoolean", GET_MASK)) return fmi3Error;
    if (!check_n(COMP, "fmi3GetBoolean", nValueReferences, nValues)) return fmi3Error;
    if ((s = hil_refresh(COMP, "fmi3GetBoolean")) > Warning) return st(s);
    for (size_t i = 0; i < nValueReferences; ++i) {
        const HilVariable *var = hil_lookup(COMP, "fmi3GetBoolean", valueReferences[i], HilBoolean);
        if (!var) return fmi3Error;
        values[i] = hil_get_boolean(COMP, var);
    }
    return st(s);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    if (!hil_allowed(COMP, "fmi3SetFloat64", SET_MASK)) return fmi3Error;
    if (!check_n(COMP, "fmi3SetFloat64", nValueReferences, nValues)) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; ++i) {
        const HilVariable *var =
            hil_lookup_settable(COMP, "fmi3SetFloat64", valueReferences[i], HilFloat64);
        if (!var || hil_set_float64(COMP, "fmi3SetFloat64", var, values[i]) != OK) return fmi3Error;
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues)
{
    if (!hil_allowed(COMP, "fmi3SetInt32", SET_MASK)) return fmi3Error;
    if (!check_n(COMP, "fmi3SetInt32", nValueReferences, nValues)) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; ++i) {
        const HilVariable *var =
            hil_lookup_settable(COMP, "fmi3SetInt32", valueReferences[i], HilInt32);
        if (!var || hil_set_int32(COMP, "fmi3SetInt32", var, values[i]) != OK) return fmi3Error;
    }
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues)
{
    if (!hil_allowed(COMP, "fmi3SetBoolean", SET_MASK)) return fmi3Error;
    if (!check_n(COMP, "fmi3SetBoolean", nValueReferences, nValues)) return fmi3Error;
    for (size_t i = 0; i < nValueReferences; ++i) {
        const HilVariable *var =
            hil_lookup_settable(COMP, "fmi3SetBoolean", valueReferences[i], HilBoolean);
        if (!var) return fmi3Error;
        hil_set_boolean(COMP, var, values[i]);
    }
    return fmi3OK;
}

/* Types this framework has no variables of: only an empty call succeeds. */
#define NO_VARIABLES(fn, ctype, qual)                                                         \
    fmi3Status fn(fmi3Instance instance, const fmi3ValueReference valueReferences[],          \
                  size_t nValueReferences, qual ctype values[], size_t nValues)               \
    {                                                                                         \
        (void)values; (void)nValues;                                                          \
        if (nValueReferences == 0) return fmi3OK;                                             \
        logError(COMP, #fn ": unknown value reference %u (no variables of this type)",        \
                 valueReferences[0]);                                                         \
        return fmi3Error;                                                                     \
    }

NO_VARIABLES(fmi3GetFloat32, fmi3Float32, )
NO_VARIABLES(fmi3GetInt8, fmi3Int8, )
NO_VARIABLES(fmi3GetUInt8, fmi3UInt8, )
NO_VARIABLES(fmi3GetInt16, fmi3Int16, )
NO_VARIABLES(fmi3GetUInt16, fmi3UInt16, )
NO_VARIABLES(fmi3GetUInt32, fmi3UInt32, )
NO_VARIABLES(fmi3GetInt64, fmi3Int64, )
NO_VARIABLES(fmi3GetUInt64, fmi3UInt64, )
NO_VARIABLES(fmi3GetString, fmi3String, )
NO_VARIABLES(fmi3SetFloat32, fmi3Float32, const)
NO_VARIABLES(fmi3SetInt8, fmi3Int8, const)
NO_VARIABLES(fmi3SetUInt8, fmi3UInt8, const)
NO_VARIABLES(fmi3SetInt16, fmi3Int16, const)
NO_VARIABLES(fmi3SetUInt16, fmi3UInt16, const)
NO_VARIABLES(fmi3SetUInt32, fmi3UInt32, const)
NO_VARIABLES(fmi3SetInt64, fmi3Int64, const)
NO_VARIABLES(fmi3SetUInt64, fmi3UInt64, const)
NO_VARIABLES(fmi3SetString, fmi3String, const)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues)
{
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    if (nValueReferences == 0) return fmi3OK;
    return st(hil_unsupported(COMP, "fmi3GetBinary"));
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues)
{
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    if (nValueReferences == 0) return fmi3OK;
    return st(hil_unsupported(COMP, "fmi3SetBinary"));
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[])
{
    (void)valueReferences; (void)nValueReferences; (void)values;
    return st(hil_unsupported(COMP, "fmi3GetClock"));
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[])
{
    (void)valueReferences; (void)nValueReferences; (void)values;
    return st(hil_unsupported(COMP, "fmi3SetClock"));
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference; (void)nDependencies;
    return st(hil_unsupported(COMP, "fmi3GetNumberOfVariableDependencies"));
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies)
{
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
    return st(hil_unsupported(COMP, "fmi3GetVariableDependencies"));
}

/* ---- FMU state ---------------------------------------------------------------------------- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    HilState *s;
    if (!hil_allowed(COMP, "fmi3GetFMUState", MASK_ANY)) return fmi3Error;
    s = hil_state_get(COMP, FMUState ? (HilState *)*FMUState : NULL);
    if (!s) return fmi3Error;
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    if (!hil_allowed(COMP, "fmi3SetFMUState", MASK_ANY)) return fmi3Error;
    return st(hil_state_set(COMP, (const HilState *)FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    (void)instance;
    if (FMUState) { free(*FMUState); *FMUState = NULL; }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    (void)instance; (void)FMUState;
    *size = hil_state_serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size)
{
    if (!FMUState || size < hil_state_serialized_size()) {
        logError(COMP, "fmi3SerializeFMUState: buffer of %lu bytes, need %lu", (unsigned long)size,
                 (unsigned long)hil_state_serialized_size());
        return fmi3Error;
    }
    hil_state_serialize((const HilState *)FMUState, serializedState);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState)
{
    HilState *s = hil_state_deserialize(COMP, serializedState, size);
    if (!s) return fmi3Error;
    *FMUState = s;
    return fmi3OK;
}

/* ---- not supported ------------------------------------------------------------------------ */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return st(hil_unsupported(COMP, "fmi3GetDirectionalDerivative"));
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return st(hil_unsupported(COMP, "fmi3GetAdjointDerivative"));
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    return st(hil_unsupported(COMP, "fmi3EnterConfigurationMode"));
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    return st(hil_unsupported(COMP, "fmi3ExitConfigurationMode"));
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    return st(hil_unsupported(COMP, "fmi3GetIntervalDecimal"));
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    (void)qualifiers;
    return st(hil_unsupported(COMP, "fmi3GetIntervalFraction"));
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return st(hil_unsupported(COMP, "fmi3GetShiftDecimal"));
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return st(hil_unsupported(COMP, "fmi3GetShiftFraction"));
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    return st(hil_unsupported(COMP, "fmi3SetIntervalDecimal"));
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return st(hil_unsupported(COMP, "fmi3SetIntervalFraction"));
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return st(hil_unsupported(COMP, "fmi3SetShiftDecimal"));
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return st(hil_unsupported(COMP, "fmi3SetShiftFraction"));
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    return st(hil_unsupported(COMP, "fmi3EvaluateDiscreteStates"));
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    (void)discreteStatesNeedUpdate; (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged; (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined; (void)nextEventTime;
    return st(hil_unsupported(COMP, "fmi3UpdateDiscreteStates"));
}

/* Model exchange: not provided (co-simulation only). */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    return st(hil_unsupported(COMP, "fmi3EnterContinuousTimeMode"));
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return st(hil_unsupported(COMP, "fmi3CompletedIntegratorStep"));
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    return st(hil_unsupported(COMP, "fmi3SetTime"));
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    return st(hil_unsupported(COMP, "fmi3SetContinuousStates"));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    (void)derivatives; (void)nContinuousStates;
    return st(hil_unsupported(COMP, "fmi3GetContinuousStateDerivatives"));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators)
{
    (void)eventIndicators; (void)nEventIndicators;
    return st(hil_unsupported(COMP, "fmi3GetEventIndicators"));
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    return st(hil_unsupported(COMP, "fmi3GetContinuousStates"));
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates)
{
    (void)nominals; (void)nContinuousStates;
    return st(hil_unsupported(COMP, "fmi3GetNominalsOfContinuousStates"));
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    (void)nEventIndicators;
    return st(hil_unsupported(COMP, "fmi3GetNumberOfEventIndicators"));
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    (void)nContinuousStates;
    return st(hil_unsupported(COMP, "fmi3GetNumberOfContinuousStates"));
}

/* ---- Co-simulation ------------------------------------------------------------------------ */

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    /* Only reachable from event mode, which this FMU does not have. */
    return st(hil_unsupported(COMP, "fmi3EnterStepMode"));
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues)
{
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    return st(hil_unsupported(COMP, "fmi3GetOutputDerivatives"));
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    Status s;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (!hil_allowed(COMP, "fmi3DoStep", MASK_STEP)) {
        if (lastSuccessfulTime) *lastSuccessfulTime = COMP->d.time_s;
        return fmi3Error;
    }
    s = hil_do_step(COMP, currentCommunicationPoint, communicationStepSize);
    if (lastSuccessfulTime)
        *lastSuccessfulTime = s <= Warning ? COMP->d.time_s : currentCommunicationPoint;
    if (s >= Error && terminateSimulation) *terminateSimulation = fmi3True;
    return st(s);
}

/* Scheduled execution: not provided. */
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference; (void)activationTime;
    return st(hil_unsupported(COMP, "fmi3ActivateModelPartition"));
}
