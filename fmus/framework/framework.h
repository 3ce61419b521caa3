/* framework.h -- FMI-version-independent core shared by fmi2.c and fmi3.c (not for models).
 *
 * fmi2.c / fmi3.c translate the FMI calls into these functions; they own the phase machine,
 * variable access through the generated tables (variables.h), step checks and FMU state.
 */
#ifndef HIL_FRAMEWORK_H
#define HIL_FRAMEWORK_H

#include "model.h"

/* Phase masks for hil_allowed(). */
#define MASK_INSTANTIATED (1u << PhaseInstantiated)
#define MASK_INIT         (1u << PhaseInitializationMode)
#define MASK_STEP         (1u << PhaseStepMode)
#define MASK_TERMINATED   (1u << PhaseTerminated)
#define MASK_ERROR        (1u << PhaseError)
#define MASK_ANY          (MASK_INSTANTIATED | MASK_INIT | MASK_STEP | MASK_TERMINATED | MASK_ERROR)

/* What an FMU state holds: a byte copy (ModelData is plain old data). */
typedef struct {
    Phase phase;
    ModelData d;
} HilState;

ModelInstance *hil_instantiate(const char *instanceName, int fmiVersion, void *env, hil_log_fn log,
                               bool loggingOn);
void hil_free(ModelInstance *comp);
/* Log and return false when comp->phase is not in mask (name = the FMI function). */
bool hil_allowed(ModelInstance *comp, const char *fn, unsigned mask);
Status hil_unsupported(ModelInstance *comp, const char *fn);

Status hil_enter_initialization(ModelInstance *comp, double startTime_s);
Status hil_exit_initialization(ModelInstance *comp);
Status hil_do_step(ModelInstance *comp, double t_s, double h_s);
Status hil_terminate(ModelInstance *comp);
Status hil_reset(ModelInstance *comp);

/* Look up vr of the given type for reading (any causality) / writing (checks causality,
 * variability and phase). Return NULL after logging the reason. */
const HilVariable *hil_lookup(ModelInstance *comp, const char *fn, unsigned vr, HilType type);
const HilVariable *hil_lookup_settable(ModelInstance *comp, const char *fn, unsigned vr, HilType type);
/* Before reading values: bring outputs up to date with inputs set since the last computation. */
Status hil_refresh(ModelInstance *comp, const char *fn);
/* Store a Float64 (rejects non-finite and out-of-[min, max] values, naming the variable). */
Status hil_set_float64(ModelInstance *comp, const char *fn, const HilVariable *var, double value);
Status hil_set_int32(ModelInstance *comp, const char *fn, const HilVariable *var, int32_t value);
void hil_set_boolean(ModelInstance *comp, const HilVariable *var, bool value);
double hil_get_float64(const ModelInstance *comp, const HilVariable *var);  /* var NULL: time */
int32_t hil_get_int32(const ModelInstance *comp, const HilVariable *var);
bool hil_get_boolean(const ModelInstance *comp, const HilVariable *var);
/* vr 0 (time) for Float64 reads. */
bool hil_is_time(unsigned vr);

HilState *hil_state_get(ModelInstance *comp, HilState *reuse);
Status hil_state_set(ModelInstance *comp, const HilState *s);
size_t hil_state_serialized_size(void);
void hil_state_serialize(const HilState *s, unsigned char *buf);
HilState *hil_state_deserialize(ModelInstance *comp, const unsigned char *buf, size_t size);

#endif /* HIL_FRAMEWORK_H */
