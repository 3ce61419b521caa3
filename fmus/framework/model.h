/* model.h -- the contract between hil's small FMI framework and one model.
 *
 * The framework (fmi2.c, fmi3.c, variables access, FMU state) is written once; a model folder
 * fmus/<model>/ provides only:
 *   variables.toml   every FMI variable (name = C field name, type, causality, variability, unit,
 *                    start, min/max, description); the build generates from it variables.h
 *                    (struct Variables, value references, start values, access tables) and the
 *                    FMI 2.0 / FMI 3.0 modelDescription.xml files, so names, value references and
 *                    units can never disagree between C and XML.
 *   config.h         MODEL_IDENTIFIER, INSTANTIATION_TOKEN (a GUID string) and `Internal`, the
 *                    model's own continuous/discrete states (plain old data: no pointers, so an
 *                    FMU state is a byte copy of ModelData).
 *   model.c          the three functions declared at the bottom of this file: equations only.
 *   readme.md        equations, parameters (unit, source) and sign conventions.
 *
 * Time comes from the master: the framework sets d.time_s = currentCommunicationPoint + h after
 * a successful step (the master computes t = t0 + k*dt from an integer tick).
 */
#ifndef HIL_MODEL_H
#define HIL_MODEL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "config.h"     /* model's: MODEL_IDENTIFIER, INSTANTIATION_TOKEN, Internal */
#include "variables.h"  /* generated: Variables, vr_<name> value references, variable tables */

typedef enum { OK = 0, Warning = 1, Discard = 2, Error = 3, Fatal = 4 } Status;

typedef enum {
    PhaseInstantiated,
    PhaseInitializationMode,
    PhaseStepMode,
    PhaseTerminated,
    PhaseError
} Phase;

/* Everything that makes up the FMU state: copied as a whole by get/setFMUstate. */
typedef struct {
    double time_s;
    Variables v;   /* FMI-visible values: parameters, inputs, outputs, locals */
    Internal x;    /* model-private states */
} ModelData;

typedef void (*hil_log_fn)(void *env, const char *instanceName, Status status,
                           const char *category, const char *message);

typedef struct ModelInstance {
    const char *instanceName;
    void *env;              /* componentEnvironment / instanceEnvironment */
    hil_log_fn log;         /* adapter to the FMI 2 or FMI 3 logger; may be NULL */
    bool loggingOn;
    Phase phase;
    int fmiVersion;         /* 2 or 3 */
    double startTime_s;
    bool dirty;             /* inputs/parameters set since outputs were last computed */
    ModelData d;
} ModelInstance;

/* Framework services for models. */
void logError(ModelInstance *comp, const char *fmt, ...);
void logInfo(ModelInstance *comp, const char *fmt, ...);

/* ---- Implemented by each model in model.c ------------------------------------------------ */

/* Leaving initialization mode: check every parameter (log the name, the expected range and the
 * value found, return Error), then compute consistent initial internal states and outputs. */
Status model_initialize(ModelInstance *comp);

/* Advance from comp->d.time_s by h_s (> 0): the model sub-steps internally so that any h_s from
 * 1e-4 s to 0.1 s is stable and accurate. Inputs are in comp->d.v. On a non-finite input return
 * Error after logError naming the input. Must leave all outputs up to date. */
Status model_do_step(ModelInstance *comp, double h_s);

/* Recompute outputs from the current internal states and inputs without advancing time
 * (called after inputs are set in initialization mode and after setFMUstate). */
Status model_update_outputs(ModelInstance *comp);

#endif /* HIL_MODEL_H */
