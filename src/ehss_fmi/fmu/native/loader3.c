/*
 * ehss-fmi native loader for pythonfmu3 FMUs (FMI 3.0, Linux): the FMI 3.0 front end.
 * Compiled together with pyhost.c (finding libpython, loading the real library, the exit
 * handler, the variable table, logging, the side channel and SIGINT; see pyhost.h).
 *
 * This library is placed in the FMU as binaries/x86_64-linux/<id>.so, with pythonfmu3's
 * library renamed to binaries/x86_64-linux/<id>_pythonfmu3.so. It exports the FMI 3.0 API
 * for model exchange and co-simulation (as the FMU's modelDescription declares them), and
 *
 *   - hands the host its own fmi3Instance and fmi3FMUState handles (a registry: a freed or
 *     foreign handle is an error, never a crash);
 *   - tracks the FMI 3.0 state machine (Instantiated, InitializationMode, EventMode,
 *     ContinuousTimeMode, StepMode, Terminated, error, fatal); every fmi3Error for a live
 *     instance puts it into the error state (ehss_error_state);
 *   - checks every argument before any Python runs: value references, types, causality
 *     and variability against the variable table, nValueReferences/nValues, array sizes,
 *     NULL pointers, the instantiation token, serialized states;
 *   - answers itself what needs no Python (fmi3EnterEventMode, fmi3EnterContinuousTimeMode,
 *     fmi3CompletedIntegratorStep, the unsupported functions), in particular every function
 *     whose pythonfmu3 implementation throws a C++ exception through the C API (Float32,
 *     Int8 ... UInt32, Binary and Clock access, variable dependencies, clocks, scheduled
 *     execution): that would abort the host;
 *   - returns the status the FMU's Python runtime reports through the side channel
 *     (fmu/runtime.py): fmi3Error for an invalid parameter, not pythonfmu3's fmi3Fatal.
 */
#include "pyhost.h"

#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- the FMI 3.0 types we need (ABI of fmi3PlatformTypes.h) --------------- */
typedef void *fmi3Instance;
typedef void *fmi3InstanceEnvironment;
typedef void *fmi3FMUState;
typedef uint32_t fmi3ValueReference;
typedef float fmi3Float32;
typedef double fmi3Float64;
typedef int8_t fmi3Int8;
typedef uint8_t fmi3UInt8;
typedef int16_t fmi3Int16;
typedef uint16_t fmi3UInt16;
typedef int32_t fmi3Int32;
typedef uint32_t fmi3UInt32;
typedef int64_t fmi3Int64;
typedef uint64_t fmi3UInt64;
typedef bool fmi3Boolean;
typedef char fmi3Char;
typedef const fmi3Char *fmi3String;
typedef uint8_t fmi3Byte;
typedef const fmi3Byte *fmi3Binary;
typedef bool fmi3Clock;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef int fmi3IntervalQualifier;
typedef int fmi3DependencyKind;
typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment, fmi3Status, fmi3String,
                                       fmi3String);
typedef void (*fmi3IntermediateUpdateCallback)(fmi3InstanceEnvironment, fmi3Float64, fmi3Boolean,
                                               fmi3Boolean, fmi3Boolean, fmi3Boolean,
                                               fmi3Boolean *, fmi3Float64 *);
typedef void (*fmi3ClockUpdateCallback)(fmi3InstanceEnvironment);
typedef void (*fmi3LockPreemptionCallback)(void);
typedef void (*fmi3UnlockPreemptionCallback)(void);

typedef const fmi3ValueReference cvr_t;

/* ---- forwarded functions: X(name, params) --------------------------------- */
#define EHSS_FMI3_FUNCTIONS(X)                                                                  \
    X(fmi3SetDebugLogging, (fmi3Instance, fmi3Boolean, size_t, const fmi3String[]))             \
    X(fmi3EnterInitializationMode,                                                              \
      (fmi3Instance, fmi3Boolean, fmi3Float64, fmi3Float64, fmi3Boolean, fmi3Float64))         \
    X(fmi3ExitInitializationMode, (fmi3Instance))                                               \
    X(fmi3Terminate, (fmi3Instance))                                                            \
    X(fmi3Reset, (fmi3Instance))                                                                \
    X(fmi3GetFloat64, (fmi3Instance, cvr_t[], size_t, fmi3Float64[], size_t))                   \
    X(fmi3GetInt32, (fmi3Instance, cvr_t[], size_t, fmi3Int32[], size_t))                       \
    X(fmi3GetInt64, (fmi3Instance, cvr_t[], size_t, fmi3Int64[], size_t))                       \
    X(fmi3GetUInt64, (fmi3Instance, cvr_t[], size_t, fmi3UInt64[], size_t))                     \
    X(fmi3GetBoolean, (fmi3Instance, cvr_t[], size_t, fmi3Boolean[], size_t))                   \
    X(fmi3GetString, (fmi3Instance, cvr_t[], size_t, fmi3String[], size_t))                     \
    X(fmi3SetFloat64, (fmi3Instance, cvr_t[], size_t, const fmi3Float64[], size_t))             \
    X(fmi3SetInt32, (fmi3Instance, cvr_t[], size_t, const fmi3Int32[], size_t))                 \
    X(fmi3SetInt64, (fmi3Instance, cvr_t[], size_t, const fmi3Int64[], size_t))                 \
    X(fmi3SetUInt64, (fmi3Instance, cvr_t[], size_t, const fmi3UInt64[], size_t))               \
    X(fmi3SetBoolean, (fmi3Instance, cvr_t[], size_t, const fmi3Boolean[], size_t))             \
    X(fmi3SetString, (fmi3Instance, cvr_t[], size_t, const fmi3String[], size_t))               \
    X(fmi3GetFMUState, (fmi3Instance, fmi3FMUState *))                                          \
    X(fmi3SetFMUState, (fmi3Instance, fmi3FMUState))                                            \
    X(fmi3FreeFMUState, (fmi3Instance, fmi3FMUState *))                                         \
    X(fmi3SerializedFMUStateSize, (fmi3Instance, fmi3FMUState, size_t *))                       \
    X(fmi3SerializeFMUState, (fmi3Instance, fmi3FMUState, fmi3Byte[], size_t))                  \
    X(fmi3DeserializeFMUState, (fmi3Instance, const fmi3Byte[], size_t, fmi3FMUState *))        \
    X(fmi3UpdateDiscreteStates, (fmi3Instance, fmi3Boolean *, fmi3Boolean *, fmi3Boolean *,     \
                                 fmi3Boolean *, fmi3Boolean *, fmi3Float64 *))                  \
    X(fmi3SetTime, (fmi3Instance, fmi3Float64))                                                 \
    X(fmi3SetContinuousStates, (fmi3Instance, const fmi3Float64[], size_t))                     \
    X(fmi3GetContinuousStateDerivatives, (fmi3Instance, fmi3Float64[], size_t))                 \
    X(fmi3GetEventIndicators, (fmi3Instance, fmi3Float64[], size_t))                            \
    X(fmi3GetContinuousStates, (fmi3Instance, fmi3Float64[], size_t))                           \
    X(fmi3GetNominalsOfContinuousStates, (fmi3Instance, fmi3Float64[], size_t))                 \
    X(fmi3GetNumberOfEventIndicators, (fmi3Instance, size_t *))                                 \
    X(fmi3GetNumberOfContinuousStates, (fmi3Instance, size_t *))                                \
    X(fmi3DoStep, (fmi3Instance, fmi3Float64, fmi3Float64, fmi3Boolean, fmi3Boolean *,          \
                   fmi3Boolean *, fmi3Boolean *, fmi3Float64 *))

static struct {
    fmi3Instance (*fmi3InstantiateModelExchange)(fmi3String, fmi3String, fmi3String, fmi3Boolean,
                                                 fmi3Boolean, fmi3InstanceEnvironment,
                                                 fmi3LogMessageCallback);
    fmi3Instance (*fmi3InstantiateCoSimulation)(fmi3String, fmi3String, fmi3String, fmi3Boolean,
                                                fmi3Boolean, fmi3Boolean, fmi3Boolean,
                                                const fmi3ValueReference[], size_t,
                                                fmi3InstanceEnvironment, fmi3LogMessageCallback,
                                                fmi3IntermediateUpdateCallback);
    void (*fmi3FreeInstance)(fmi3Instance);
#define EHSS_MEMBER(name, params) fmi3Status(*name) params;
    EHSS_FMI3_FUNCTIONS(EHSS_MEMBER)
#undef EHSS_MEMBER
} real;

/* ---- binding to the real library (the hook of pyhost.c) -------------------- */
int ehss_front_bind(void *handle, const char *path)
{
    if (handle == NULL) {
        memset(&real, 0, sizeof real);
        return 1;
    }
#define EHSS_LOOKUP(name)                                                                    \
    do {                                                                                     \
        *(void **)(&real.name) = dlsym(handle, #name);                                       \
        if (real.name == NULL) {                                                             \
            snprintf(ehss_error, sizeof ehss_error, "%s does not export %s", path, #name);   \
            return 0;                                                                        \
        }                                                                                    \
    } while (0)
    EHSS_LOOKUP(fmi3InstantiateModelExchange);
    EHSS_LOOKUP(fmi3InstantiateCoSimulation);
    EHSS_LOOKUP(fmi3FreeInstance);
#define EHSS_LOOKUP_X(name, params) EHSS_LOOKUP(name);
    EHSS_FMI3_FUNCTIONS(EHSS_LOOKUP_X)
#undef EHSS_LOOKUP_X
#undef EHSS_LOOKUP
    return 1;
}

/* ---- instances, FMU states and the FMI 3.0 state machine -------------------- */
enum { EHSS_INSTANTIATED, EHSS_CONFIGURATION, EHSS_INIT_MODE, EHSS_EVENT_MODE, EHSS_CT_MODE,
       EHSS_STEP_MODE, EHSS_TERMINATED, EHSS_ERROR, EHSS_FATAL };
static const char *const ehss_mode_names[] = {
    "Instantiated", "ConfigurationMode", "InitializationMode", "EventMode", "ContinuousTimeMode",
    "StepMode",     "Terminated",        "error",              "fatal"};
#define EHSS_ANY_BUT_FATAL (M(EHSS_FATAL) - 1u)
#define EHSS_INSTANCE_MAGIC 0x45485333u /* "EHS3" */
#define EHSS_STATE_MAGIC 0x53544133u    /* "STA3" */
#define EHSS_SERIAL_MAGIC "EHSSFMU\x03"
#define EHSS_SERIAL_HEADER 10 /* 8 bytes magic, 1 byte mode, 1 byte interface */

typedef struct ehss_instance {
    ehss_handle h; /* first: the registry's link and tag */
    fmi3Instance real;
    char name[256];
    fmi3LogMessageCallback logger;
    fmi3InstanceEnvironment env;
    int logging_on;
    int cs; /* 1: instantiated for co-simulation, 0: model exchange */
    int mode;
} ehss_instance;

typedef struct ehss_fmustate {
    ehss_handle h; /* first: the registry's link and tag */
    ehss_instance *owner;
    void *real; /* pythonfmu3's state (a Python object) */
    int mode;   /* the instance's mode when the state was taken */
    int cs;     /* ... and its interface */
} ehss_fmustate;

static ehss_registry ehss_instances = EHSS_REGISTRY_INIT; /* live ehss_instance handles */
static ehss_registry ehss_states = EHSS_REGISTRY_INIT;    /* live ehss_fmustate handles */

/* Log through the host's logger (pyhost.c's ehss_log ends here). Warnings and worse always
   (as the Reference FMUs do); fmi3OK messages only with logging on. */
void ehss_front_log(void *p, int s, const char *msg)
{
    ehss_instance *inst = p;
    if (inst->logger == NULL) return;
    if (s == fmi3OK && !inst->logging_on) return;
    inst->logger(inst->env, (fmi3Status)s, ehss_status_category(s), msg);
}

/* What pythonfmu3's library logs goes to the host's logger through here: the library may
   call it although the host gave no logger (FMI 3.0 allows logMessage = NULL). */
static void ehss_real_logger(fmi3InstanceEnvironment env, fmi3Status s, fmi3String category,
                             fmi3String message)
{
    ehss_instance *inst = env;
    if (inst == NULL || inst->logger == NULL) return;
    inst->logger(inst->env, s, category ? category : "", message ? message : "");
}

/* The instance behind c, or NULL (c NULL, freed or not from this FMU). */
static ehss_instance *ehss_instance_of(fmi3Instance c, const char *function)
{
    return (ehss_instance *)ehss_live_instance(&ehss_instances, c, function, "fmi3Instance");
}

/* The live FMU state s (of any instance of this FMU), or NULL. */
static ehss_fmustate *ehss_state_of(void *s) { return (ehss_fmustate *)ehss_live(&ehss_states, s); }

static void ehss_unlink_state(ehss_fmustate *s) { ehss_unregister(&ehss_states, &s->h); }

static int ehss_owned_by(const ehss_handle *h, const void *inst)
{
    return ((const ehss_fmustate *)h)->owner == inst;
}

static const char *ehss_interface_name(int cs) { return cs ? "co-simulation" : "model exchange"; }

/* Check that `function` may be called in the instance's current mode. */
static const ehss_machine ehss_fmi3_machine = {ehss_mode_names, EHSS_ERROR, EHSS_FATAL,
                                                "fmi3FreeInstance"};

static fmi3Status ehss_allowed(ehss_instance *inst, const char *function, unsigned allowed)
{
    char context[64];
    snprintf(context, sizeof context, "FMI 3.0 state machine, %s", ehss_interface_name(inst->cs));
    return (fmi3Status)ehss_mode_allows(inst, &ehss_fmi3_machine, inst->mode, function, allowed,
                                        context);
}

/* Every fmi3Error the loader returns for a live instance puts it into FMI's error state
   (FMI 3.0, section 2.2.3: after fmi3Error "the simulation cannot be continued" unless a
   previously retrieved FMU state is restored with fmi3SetFMUState, or fmi3Reset or
   fmi3FreeInstance is called): then only the get functions (for debugging), the FMU-state
   functions, fmi3Reset and fmi3FreeInstance are allowed (fmi3SetFMUState of a state taken
   earlier goes back to that state's mode), as the Reference FMUs do. A fatal instance
   stays fatal. */
static fmi3Status ehss_error_state(ehss_instance *inst)
{
    if (inst->mode != EHSS_FATAL) inst->mode = EHSS_ERROR;
    return fmi3Error;
}

#define EHSS_BEGIN(fn, allowed)                                                   \
    ehss_instance *inst = ehss_instance_of(c, fn);                                \
    if (inst == NULL) return fmi3Error;                                           \
    {                                                                             \
        fmi3Status a_ = ehss_allowed(inst, fn, allowed);                          \
        if (a_ == fmi3Error) return ehss_error_state(inst);                       \
        if (a_ != fmi3OK) return a_;                                              \
    }                                                                             \
    if (real.fmi3FreeInstance == NULL) return fmi3Error

/* EHSS_BEGIN for a function of one interface only (want_cs: co-simulation). */
#define EHSS_BEGIN_ONLY(fn, allowed, want_cs)                                                 \
    ehss_instance *inst = ehss_instance_of(c, fn);                                            \
    if (inst == NULL) return fmi3Error;                                                       \
    if (inst->mode != EHSS_FATAL && inst->cs != (want_cs)) {                                  \
        ehss_log(inst, fmi3Error, "%s is a %s function; this instance was instantiated for %s", \
                 fn, ehss_interface_name(want_cs), ehss_interface_name(inst->cs));            \
        return ehss_error_state(inst);                                                        \
    }                                                                                         \
    {                                                                                         \
        fmi3Status a_ = ehss_allowed(inst, fn, allowed);                                      \
        if (a_ == fmi3Error) return ehss_error_state(inst);                                   \
        if (a_ != fmi3OK) return a_;                                                          \
    }                                                                                         \
    if (real.fmi3FreeInstance == NULL) return fmi3Error

/* The status of a call forwarded with EHSS_FORWARD_CALL (pyhost.h): what pythonfmu3
   returned, raised to what the Python side reported (ehss_loader_report). */
static fmi3Status ehss_merge(ehss_instance *inst, const char *fn, fmi3Status st, ehss_call *call)
{
    if (st == fmi3Fatal) {
        /* a Python exception escaped the FMU's runtime: pythonfmu3 has released the
           instance's Python objects, so nothing but freeing (leaking) it is safe */
        inst->mode = EHSS_FATAL;
        ehss_log(inst, fmi3Fatal, "%s: the Python side of %s failed (see the messages above); "
                 "the instance is unusable", fn, ehss_model_name());
        return fmi3Fatal;
    }
    if (call->status > (int)st) st = (fmi3Status)call->status;
    if (st == fmi3Error) inst->mode = EHSS_ERROR;
    return st;
}


/* ---- the model (from the variable table) --------------------------------------- */
static int ehss_has_interface(int cs)
{
    const char *v = ehss_table_value("interfaces");
    if (v == NULL) return 1; /* no table: not checked */
    return strstr(v, cs ? "CoSimulation" : "ModelExchange") != NULL;
}

static long ehss_table_count(const char *key)
{
    const char *v = ehss_table_value(key);
    return v ? strtol(v, NULL, 10) : -1;
}

/* ---- argument checks ------------------------------------------------------- */
/* Type letters of the variable table (ehss_fmi.fmu.native.wrap.variable_table). */
static const char *ehss_type_name(char t)
{
    switch (t) {
    case 'F': return "Float64";
    case 'f': return "Float32";
    case 'c': return "Int8";
    case 'C': return "UInt8";
    case 'h': return "Int16";
    case 'H': return "UInt16";
    case 'I': return "Int32";
    case 'J': return "UInt32";
    case 'L': return "Int64";
    case 'E': return "Enumeration";
    case 'U': return "UInt64";
    case 'B': return "Boolean";
    case 'S': return "String";
    case 'Y': return "Binary";
    case 'K': return "Clock";
    default: return "?";
    }
}

static const ehss_var *ehss_find_typed(const char *types, unsigned vr)
{
    for (const char *t = types; *t; ++t) {
        const ehss_var *v = ehss_find_var(*t, vr);
        if (v) return v;
    }
    return NULL;
}

static int ehss_finite(double x) { return x == x && x - x == 0.0; }

/* vr[] of nvr value references of one of `types` (the first letter names the accessor's
   type) with nValues values in `values`; for a set also ones that may be set now. */
static fmi3Status ehss_check_vrs(ehss_instance *inst, const char *fn, const char *types,
                                 const fmi3ValueReference vr[], size_t nvr, const void *values,
                                 size_t nvalues, int set)
{
    size_t need = 0;
    if (nvr > (size_t)INT_MAX || nvalues > (size_t)INT_MAX) {
        ehss_log(inst, fmi3Error, "%s: nValueReferences = %zu, nValues = %zu are not valid sizes",
                 fn, nvr, nvalues);
        return fmi3Error;
    }
    if (nvr > 0 && vr == NULL) {
        ehss_log(inst, fmi3Error, "%s: nValueReferences = %zu but the valueReferences array is "
                 "NULL", fn, nvr);
        return fmi3Error;
    }
    if (nvalues > 0 && values == NULL) {
        ehss_log(inst, fmi3Error, "%s: nValues = %zu but the values array is NULL", fn, nvalues);
        return fmi3Error;
    }
    if (!ehss_have_table) {
        if (nvr != nvalues) {
            ehss_log(inst, fmi3Error, "%s: nValues = %zu but nValueReferences = %zu (the model "
                     "has scalar variables only)", fn, nvalues, nvr);
            return fmi3Error;
        }
        return fmi3OK;
    }
    for (size_t i = 0; i < nvr; ++i) {
        const ehss_var *v = ehss_find_typed(types, vr[i]);
        if (v == NULL) {
            const ehss_var *other = ehss_find_any_type(vr[i]);
            if (other != NULL)
                ehss_log(inst, fmi3Error, "%s: value reference %u (valueReferences[%zu]) is the "
                         "%s variable %s, not a%s %s", fn, vr[i], i, ehss_type_name(other->type),
                         other->name, strchr("IEU", types[0]) ? "n" : "",
                         ehss_type_name(types[0]));
            else
                ehss_log(inst, fmi3Error, "%s: unknown value reference %u (valueReferences[%zu]): "
                         "%s has no %s variable with it", fn, vr[i], i, ehss_model_name(),
                         ehss_type_name(types[0]));
            return fmi3Error;
        }
        need += v->nvalues;
        if (!set) continue;
        switch (v->causality) {
        case EHSS_C_INPUT:
            if (inst->mode == EHSS_CT_MODE && v->variability != EHSS_V_CONTINUOUS) {
                ehss_log(inst, fmi3Error, "%s: %s (vr %u) is a %s input: set it in EventMode, not "
                         "in ContinuousTimeMode", fn, v->name, vr[i],
                         ehss_variability_names[v->variability]);
                return fmi3Error;
            }
            break;
        case EHSS_C_PARAMETER:
            if (v->variability == EHSS_V_CONSTANT) {
                ehss_log(inst, fmi3Error, "%s: %s (vr %u) is a constant", fn, v->name, vr[i]);
                return fmi3Error;
            }
            if (v->variability == EHSS_V_FIXED && inst->mode != EHSS_INSTANTIATED &&
                inst->mode != EHSS_INIT_MODE) {
                ehss_log(inst, fmi3Error, "%s: %s (vr %u) is a fixed parameter: set it before "
                         "fmi3ExitInitializationMode (the instance is in state %s)", fn, v->name,
                         vr[i], ehss_mode_names[inst->mode]);
                return fmi3Error;
            }
            if (inst->mode == EHSS_CT_MODE) {
                ehss_log(inst, fmi3Error, "%s: %s (vr %u) is a tunable parameter: set it in "
                         "EventMode, not in ContinuousTimeMode", fn, v->name, vr[i]);
                return fmi3Error;
            }
            break;
        default:
            ehss_log(inst, fmi3Error, "%s: %s (vr %u) is %s %s variable; only inputs and "
                     "parameters can be set", fn, v->name, vr[i],
                     v->causality == EHSS_C_OUTPUT || v->causality == EHSS_C_INPUT ||
                             v->causality == EHSS_C_INDEPENDENT
                         ? "an"
                         : "a",
                     ehss_causality_names[v->causality]);
            return fmi3Error;
        }
    }
    if (need != nvalues) {
        ehss_log(inst, fmi3Error, "%s: nValues = %zu but the %zu value reference%s need%s %zu "
                 "value%s", fn, nvalues, nvr, nvr == 1 ? "" : "s", nvr == 1 ? "s" : "", need,
                 need == 1 ? "" : "s");
        return fmi3Error;
    }
    return fmi3OK;
}

/* An array of the continuous states (or their derivatives, nominals) of size n. */
static fmi3Status ehss_check_states(ehss_instance *inst, const char *fn, const void *a, size_t n,
                                    const char *what, const char *key)
{
    long want = ehss_table_count(key);
    if (want >= 0 && n != (size_t)want) {
        ehss_log(inst, fmi3Error, "%s: %s = %zu but %s has %ld", fn, what, n, ehss_model_name(),
                 want);
        return fmi3Error;
    }
    if (n > 0 && a == NULL) {
        ehss_log(inst, fmi3Error, "%s: %s = %zu but the array is NULL", fn, what, n);
        return fmi3Error;
    }
    return fmi3OK;
}

#define EHSS_NONNULL(fn, p, what)                                            \
    do {                                                                     \
        if ((p) == NULL) {                                                   \
            ehss_log(inst, fmi3Error, "%s: %s is NULL", fn, what);           \
            return ehss_error_state(inst);                                   \
        }                                                                    \
    } while (0)

/* ---- exported FMI 3.0 API: instances ------------------------------------------ */
EHSS_EXPORT const char *fmi3GetVersion(void) { return "3.0"; }

static fmi3Instance ehss_instantiate(int cs, fmi3String instanceName, fmi3String token,
                                     fmi3String resourcePath, fmi3Boolean visible,
                                     fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                     fmi3Boolean earlyReturnAllowed,
                                     const fmi3ValueReference required[], size_t nrequired,
                                     fmi3InstanceEnvironment env, fmi3LogMessageCallback logger)
{
    const char *fn = cs ? "fmi3InstantiateCoSimulation" : "fmi3InstantiateModelExchange";
    ehss_instance tmp, *inst;
    fmi3Status st;
    memset(&tmp, 0, sizeof tmp);
    tmp.logger = logger;
    tmp.env = env;
    tmp.logging_on = loggingOn != 0;
    tmp.cs = cs;
    snprintf(tmp.name, sizeof tmp.name, "%s", instanceName ? instanceName : "");
    if (!ehss_ensure_loaded()) {
        if (logger != NULL)
            logger(env, fmi3Error, "logStatusError", ehss_error);
        else
            fprintf(stderr, "ehss-fmi native loader: %s\n", ehss_error);
        return NULL;
    }
    if (instanceName == NULL || instanceName[0] == '\0') {
        ehss_log(&tmp, fmi3Error, "%s: instanceName is %s", fn, instanceName ? "empty" : "NULL");
        return NULL;
    }
    if (!ehss_has_interface(cs)) {
        ehss_log(&tmp, fmi3Error, "%s: %s has no %s interface (modelDescription.xml)", fn,
                 ehss_model_name(), cs ? "CoSimulation" : "ModelExchange");
        return NULL;
    }
    if (token == NULL || (ehss_guid[0] != '\0' && strcmp(token, ehss_guid) != 0)) {
        ehss_log(&tmp, fmi3Error, "%s: instantiationToken %s does not match this FMU's %s", fn,
                 token ? token : "NULL", ehss_guid);
        return NULL;
    }
    if (resourcePath == NULL) {
        ehss_log(&tmp, fmi3Error, "%s: resourcePath is NULL (%s needs its resources)", fn,
                 ehss_model_name());
        return NULL;
    }
    if (cs && eventModeUsed) {
        ehss_log(&tmp, fmi3Error, "%s: eventModeUsed = true but %s has no event mode "
                 "(hasEventMode = false)", fn, ehss_model_name());
        return NULL;
    }
    if (cs && nrequired > 0 && required == NULL) {
        ehss_log(&tmp, fmi3Error, "%s: nRequiredIntermediateVariables = %zu but the array is "
                 "NULL", fn, nrequired);
        return NULL;
    }
    if (ehss_warning[0] != '\0')
        ehss_log(&tmp, fmi3Warning, "ehss-fmi native loader: %s", ehss_warning);
    if (ehss_notes[0] != '\0') ehss_log(&tmp, fmi3OK, "ehss-fmi native loader: %s", ehss_notes);

    inst = calloc(1, sizeof *inst);
    if (inst == NULL) {
        ehss_log(&tmp, fmi3Error, "%s: out of memory", fn);
        return NULL;
    }
    *inst = tmp;
    inst->h.magic = EHSS_INSTANCE_MAGIC;
    inst->mode = EHSS_INSTANTIATED;
    {
        ehss_sigint_guard sigint;
        int reported;
        ehss_sigint_save(&sigint);
        /* the real library logs through ehss_real_logger with the loader's instance as its
           environment; it never sees the host's intermediate-update callback (the FMU does
           not return early) */
        EHSS_RECORDED_CALL(inst, fn, reported, {
            if (cs)
                inst->real = real.fmi3InstantiateCoSimulation(instanceName, token, resourcePath,
                                                              visible, loggingOn, false,
                                                              earlyReturnAllowed, required,
                                                              nrequired, inst, ehss_real_logger,
                                                              NULL);
            else
                inst->real = real.fmi3InstantiateModelExchange(instanceName, token,
                                                               resourcePath, visible, loggingOn,
                                                               inst, ehss_real_logger);
        });
        ehss_sigint_restore(&sigint);
        st = (fmi3Status)reported;
    }
    if (inst->real == NULL || st >= fmi3Error) {
        ehss_log(inst, fmi3Error, "%s: %s could not be instantiated%s", fn, ehss_model_name(),
                 inst->real == NULL ? " (see the messages above)" : "");
        if (inst->real != NULL) real.fmi3FreeInstance(inst->real);
        free(inst);
        ehss_deliver_interrupt();
        return NULL;
    }
    ehss_register(&ehss_instances, &inst->h);
    ehss_deliver_interrupt();
    return inst;
}

EHSS_EXPORT fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName,
                                                      fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible,
                                                      fmi3Boolean loggingOn,
                                                      fmi3InstanceEnvironment env,
                                                      fmi3LogMessageCallback logMessage)
{
    return ehss_instantiate(0, instanceName, instantiationToken, resourcePath, visible, loggingOn,
                            false, false, NULL, 0, env, logMessage);
}

EHSS_EXPORT fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment env,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)intermediateUpdate;
    return ehss_instantiate(1, instanceName, instantiationToken, resourcePath, visible, loggingOn,
                            eventModeUsed, earlyReturnAllowed, requiredIntermediateVariables,
                            nRequiredIntermediateVariables, env, logMessage);
}

EHSS_EXPORT fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption)
{
    ehss_instance tmp;
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)clockUpdate;
    (void)lockPreemption; (void)unlockPreemption;
    memset(&tmp, 0, sizeof tmp);
    tmp.logger = logMessage;
    tmp.env = env;
    tmp.logging_on = loggingOn != 0;
    snprintf(tmp.name, sizeof tmp.name, "%s", instanceName ? instanceName : "");
    (void)ehss_ensure_loaded(); /* for the model name */
    ehss_log(&tmp, fmi3Error, "fmi3InstantiateScheduledExecution: %s has no "
             "ScheduledExecution interface (modelDescription.xml)", ehss_model_name());
    return NULL;
}

static void ehss_release_state(ehss_fmustate *s)
{
    ehss_unlink_state(s);
    if (s->real != NULL && s->owner->mode != EHSS_FATAL && real.fmi3FreeFMUState != NULL) {
        void *r = s->real;
        real.fmi3FreeFMUState(s->owner->real, &r);
    }
    s->h.magic = 0;
    free(s);
}

EHSS_EXPORT void fmi3FreeInstance(fmi3Instance c)
{
    ehss_instance *inst;
    ehss_fmustate *s;
    if (c == NULL) return; /* FMI 3.0: nothing to free */
    inst = ehss_instance_of(c, "fmi3FreeInstance");
    if (inst == NULL) return;
    /* its FMU states go with it */
    while ((s = (ehss_fmustate *)ehss_find(&ehss_states, ehss_owned_by, inst)) != NULL)
        ehss_release_state(s);
    ehss_unregister(&ehss_instances, &inst->h);
    if (inst->mode != EHSS_FATAL && real.fmi3FreeInstance != NULL) {
        int reported;
        EHSS_RECORDED_CALL(inst, "fmi3FreeInstance", reported, real.fmi3FreeInstance(inst->real));
        (void)reported; /* nothing to return it to */
    }
    /* after fmi3Fatal pythonfmu3 has already released the instance's Python objects once;
       freeing it again would release them twice, so it is leaked instead */
    inst->h.magic = 0;
    free(inst);
    ehss_deliver_interrupt();
}

EHSS_EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n,
                                           const fmi3String cats[])
{
    fmi3Status st;
    EHSS_BEGIN("fmi3SetDebugLogging", EHSS_ANY_BUT_FATAL);
    if (ehss_check_categories(inst, "fmi3SetDebugLogging", n, cats) != EHSS_ST_OK)
        return ehss_error_state(inst);
    inst->logging_on = on != 0;
    EHSS_FORWARD_CALL(inst, "fmi3SetDebugLogging", st, real.fmi3SetDebugLogging(inst->real, on, n, cats));
    EHSS_RETURN(st);
}

/* ---- the state machine ---------------------------------------------------------- */
EHSS_EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tolDef,
                                                   fmi3Float64 tol, fmi3Float64 t0,
                                                   fmi3Boolean stopDef, fmi3Float64 t1)
{
    fmi3Status st;
    EHSS_BEGIN("fmi3EnterInitializationMode", M(EHSS_INSTANTIATED));
    if (!ehss_finite(t0)) {
        ehss_log(inst, fmi3Error, "fmi3EnterInitializationMode: startTime = %g is not finite", t0);
        return ehss_error_state(inst);
    }
    if (stopDef && !(t1 >= t0)) {
        ehss_log(inst, fmi3Error, "fmi3EnterInitializationMode: stopTime = %.17g is before "
                 "startTime = %.17g", t1, t0);
        return ehss_error_state(inst);
    }
    if (tolDef && !(tol > 0.0 && ehss_finite(tol))) {
        ehss_log(inst, fmi3Error, "fmi3EnterInitializationMode: tolerance = %g is not a positive "
                 "number", tol);
        return ehss_error_state(inst);
    }
    EHSS_FORWARD_CALL(inst, "fmi3EnterInitializationMode", st,
                      real.fmi3EnterInitializationMode(inst->real, tolDef, tol, t0, stopDef, t1));
    if (st <= fmi3Warning) inst->mode = EHSS_INIT_MODE;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
{
    fmi3Status st;
    EHSS_BEGIN("fmi3ExitInitializationMode", M(EHSS_INIT_MODE));
    EHSS_FORWARD_CALL(inst, "fmi3ExitInitializationMode", st,
                      real.fmi3ExitInitializationMode(inst->real));
    /* FMI 3.0: model exchange continues in EventMode, co-simulation without event mode in
       StepMode */
    if (st <= fmi3Warning) inst->mode = inst->cs ? EHSS_STEP_MODE : EHSS_EVENT_MODE;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi3Status fmi3EnterEventMode(fmi3Instance c)
{
    EHSS_BEGIN("fmi3EnterEventMode", M(EHSS_CT_MODE) | M(EHSS_STEP_MODE));
    if (inst->cs) {
        ehss_log(inst, fmi3Error, "fmi3EnterEventMode: this co-simulation instance runs without "
                 "event mode (eventModeUsed = false; %s has hasEventMode = false)",
                 ehss_model_name());
        return ehss_error_state(inst);
    }
    inst->mode = EHSS_EVENT_MODE; /* nothing to tell the model: no Python runs */
    return fmi3OK;
}

EHSS_EXPORT fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c)
{
    EHSS_BEGIN_ONLY("fmi3EnterContinuousTimeMode", M(EHSS_EVENT_MODE), 0);
    inst->mode = EHSS_CT_MODE;
    return fmi3OK;
}

EHSS_EXPORT fmi3Status fmi3EnterStepMode(fmi3Instance c)
{
    EHSS_BEGIN_ONLY("fmi3EnterStepMode", M(EHSS_EVENT_MODE) | M(EHSS_INIT_MODE), 1);
    ehss_log(inst, fmi3Error, "fmi3EnterStepMode: this co-simulation instance runs without event "
             "mode: it is in StepMode after fmi3ExitInitializationMode");
    return ehss_error_state(inst);
}

EHSS_EXPORT fmi3Status fmi3EnterConfigurationMode(fmi3Instance c)
{
    EHSS_BEGIN("fmi3EnterConfigurationMode",
               M(EHSS_INSTANTIATED) | M(EHSS_EVENT_MODE) | M(EHSS_STEP_MODE));
    ehss_log(inst, fmi3Error, "fmi3EnterConfigurationMode: %s has no structural parameters",
             ehss_model_name());
    return ehss_error_state(inst);
}

EHSS_EXPORT fmi3Status fmi3ExitConfigurationMode(fmi3Instance c)
{
    EHSS_BEGIN("fmi3ExitConfigurationMode", M(EHSS_CONFIGURATION));
    inst->mode = EHSS_INSTANTIATED;
    return fmi3OK;
}

EHSS_EXPORT fmi3Status fmi3Terminate(fmi3Instance c)
{
    fmi3Status st;
    EHSS_BEGIN("fmi3Terminate", M(EHSS_EVENT_MODE) | M(EHSS_CT_MODE) | M(EHSS_STEP_MODE));
    EHSS_FORWARD_CALL(inst, "fmi3Terminate", st, real.fmi3Terminate(inst->real));
    if (st <= fmi3Warning) inst->mode = EHSS_TERMINATED;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi3Status fmi3Reset(fmi3Instance c)
{
    fmi3Status st;
    EHSS_BEGIN("fmi3Reset", EHSS_ANY_BUT_FATAL);
    EHSS_FORWARD_CALL(inst, "fmi3Reset", st, real.fmi3Reset(inst->real));
    if (st <= fmi3Warning) inst->mode = EHSS_INSTANTIATED;
    EHSS_RETURN(st);
}

/* ---- variables ------------------------------------------------------------------ */
#define EHSS_ALL_GET_MODES                                                                   \
    (M(EHSS_INSTANTIATED) | M(EHSS_CONFIGURATION) | M(EHSS_INIT_MODE) | M(EHSS_EVENT_MODE) | \
     M(EHSS_CT_MODE) | M(EHSS_STEP_MODE) | M(EHSS_TERMINATED) | M(EHSS_ERROR))
#define EHSS_ALL_SET_MODES                                                                   \
    (M(EHSS_INSTANTIATED) | M(EHSS_CONFIGURATION) | M(EHSS_INIT_MODE) | M(EHSS_EVENT_MODE) | \
     M(EHSS_STEP_MODE))

#define EHSS_GETTER(fname, ctype, types)                                                       \
    EHSS_EXPORT fmi3Status fname(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,    \
                                 ctype v[], size_t nv)                                         \
    {                                                                                          \
        fmi3Status st;                                                                         \
        EHSS_BEGIN(#fname, EHSS_ALL_GET_MODES);                                                \
        if (ehss_check_vrs(inst, #fname, types, vr, nvr, v, nv, 0) != fmi3OK) return ehss_error_state(inst); \
        if (nvr == 0) return fmi3OK;                                                           \
        EHSS_FORWARD_CALL(inst, #fname, st, real.fname(inst->real, vr, nvr, v, nv));           \
        EHSS_RETURN(st);                                                                       \
    }
#define EHSS_SETTER(fname, ctype, types, modes)                                                \
    EHSS_EXPORT fmi3Status fname(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,    \
                                 const ctype v[], size_t nv)                                   \
    {                                                                                          \
        fmi3Status st;                                                                         \
        EHSS_BEGIN(#fname, modes);                                                             \
        if (ehss_check_vrs(inst, #fname, types, vr, nvr, v, nv, 1) != fmi3OK) return ehss_error_state(inst); \
        if (nvr == 0) return fmi3OK;                                                           \
        EHSS_FORWARD_CALL(inst, #fname, st, real.fname(inst->real, vr, nvr, v, nv));           \
        EHSS_RETURN(st);                                                                       \
    }
EHSS_GETTER(fmi3GetFloat64, fmi3Float64, "F")
EHSS_GETTER(fmi3GetInt32, fmi3Int32, "I")
EHSS_GETTER(fmi3GetInt64, fmi3Int64, "LE")
EHSS_GETTER(fmi3GetUInt64, fmi3UInt64, "U")
EHSS_GETTER(fmi3GetBoolean, fmi3Boolean, "B")
EHSS_GETTER(fmi3GetString, fmi3String, "S")
/* continuous inputs may be set in ContinuousTimeMode too (ehss_check_vrs checks which) */
EHSS_SETTER(fmi3SetFloat64, fmi3Float64, "F", EHSS_ALL_SET_MODES | M(EHSS_CT_MODE))
EHSS_SETTER(fmi3SetInt32, fmi3Int32, "I", EHSS_ALL_SET_MODES)
EHSS_SETTER(fmi3SetInt64, fmi3Int64, "LE", EHSS_ALL_SET_MODES)
EHSS_SETTER(fmi3SetUInt64, fmi3UInt64, "U", EHSS_ALL_SET_MODES)
EHSS_SETTER(fmi3SetBoolean, fmi3Boolean, "B", EHSS_ALL_SET_MODES)

EHSS_EXPORT fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                     const fmi3String v[], size_t nv)
{
    fmi3Status st;
    EHSS_BEGIN("fmi3SetString", EHSS_ALL_SET_MODES);
    if (ehss_check_vrs(inst, "fmi3SetString", "S", vr, nvr, v, nv, 1) != fmi3OK) return ehss_error_state(inst);
    for (size_t i = 0; i < nv; ++i)
        if (v[i] == NULL) {
            ehss_log(inst, fmi3Error, "fmi3SetString: values[%zu] is NULL", i);
            return ehss_error_state(inst);
        }
    if (nvr == 0) return fmi3OK;
    EHSS_FORWARD_CALL(inst, "fmi3SetString", st, real.fmi3SetString(inst->real, vr, nvr, v, nv));
    EHSS_RETURN(st);
}

/* Types the FMUs never declare (and pythonfmu3 does not implement: its versions throw a C++
   exception through the C API). Checked like the others; an empty call is fmi3OK. */
#define EHSS_NO_GETTER(fname, ctype, types)                                                    \
    EHSS_EXPORT fmi3Status fname(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,    \
                                 ctype v[], size_t nv)                                         \
    {                                                                                          \
        EHSS_BEGIN(#fname, EHSS_ALL_GET_MODES);                                                \
        if (ehss_check_vrs(inst, #fname, types, vr, nvr, v, nv, 0) != fmi3OK) return ehss_error_state(inst); \
        return fmi3OK;                                                                         \
    }
#define EHSS_NO_SETTER(fname, ctype, types)                                                    \
    EHSS_EXPORT fmi3Status fname(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,    \
                                 const ctype v[], size_t nv)                                   \
    {                                                                                          \
        EHSS_BEGIN(#fname, EHSS_ALL_SET_MODES | M(EHSS_CT_MODE));                              \
        if (ehss_check_vrs(inst, #fname, types, vr, nvr, v, nv, 1) != fmi3OK) return ehss_error_state(inst); \
        return fmi3OK;                                                                         \
    }
EHSS_NO_GETTER(fmi3GetFloat32, fmi3Float32, "f")
EHSS_NO_GETTER(fmi3GetInt8, fmi3Int8, "c")
EHSS_NO_GETTER(fmi3GetUInt8, fmi3UInt8, "C")
EHSS_NO_GETTER(fmi3GetInt16, fmi3Int16, "h")
EHSS_NO_GETTER(fmi3GetUInt16, fmi3UInt16, "H")
EHSS_NO_GETTER(fmi3GetUInt32, fmi3UInt32, "J")
EHSS_NO_SETTER(fmi3SetFloat32, fmi3Float32, "f")
EHSS_NO_SETTER(fmi3SetInt8, fmi3Int8, "c")
EHSS_NO_SETTER(fmi3SetUInt8, fmi3UInt8, "C")
EHSS_NO_SETTER(fmi3SetInt16, fmi3Int16, "h")
EHSS_NO_SETTER(fmi3SetUInt16, fmi3UInt16, "H")
EHSS_NO_SETTER(fmi3SetUInt32, fmi3UInt32, "J")

EHSS_EXPORT fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                     size_t sizes[], fmi3Binary v[], size_t nv)
{
    EHSS_BEGIN("fmi3GetBinary", EHSS_ALL_GET_MODES);
    if (nv > 0 && sizes == NULL) {
        ehss_log(inst, fmi3Error, "fmi3GetBinary: nValues = %zu but valueSizes is NULL", nv);
        return ehss_error_state(inst);
    }
    if (ehss_check_vrs(inst, "fmi3GetBinary", "Y", vr, nvr, v, nv, 0) != fmi3OK) return ehss_error_state(inst);
    return fmi3OK;
}

EHSS_EXPORT fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                     const size_t sizes[], const fmi3Binary v[], size_t nv)
{
    EHSS_BEGIN("fmi3SetBinary", EHSS_ALL_SET_MODES);
    if (nv > 0 && sizes == NULL) {
        ehss_log(inst, fmi3Error, "fmi3SetBinary: nValues = %zu but valueSizes is NULL", nv);
        return ehss_error_state(inst);
    }
    if (ehss_check_vrs(inst, "fmi3SetBinary", "Y", vr, nvr, v, nv, 1) != fmi3OK) return ehss_error_state(inst);
    return fmi3OK;
}

EHSS_EXPORT fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                    fmi3Clock v[])
{
    EHSS_BEGIN("fmi3GetClock", EHSS_ALL_GET_MODES);
    if (ehss_check_vrs(inst, "fmi3GetClock", "K", vr, nvr, v, nvr, 0) != fmi3OK) return ehss_error_state(inst);
    return fmi3OK;
}

EHSS_EXPORT fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Clock v[])
{
    EHSS_BEGIN("fmi3SetClock", EHSS_ALL_SET_MODES);
    if (ehss_check_vrs(inst, "fmi3SetClock", "K", vr, nvr, v, nvr, 1) != fmi3OK) return ehss_error_state(inst);
    return fmi3OK;
}

/* ---- FMU states: the loader hands out its own handles ----------------------- */
#define EHSS_STATE_MODES EHSS_ANY_BUT_FATAL

static ehss_fmustate *ehss_checked_state(ehss_instance *inst, const char *fn, void *s)
{
    ehss_fmustate *st;
    if (s == NULL) {
        ehss_log(inst, fmi3Error, "%s: the FMU state is NULL", fn);
        return NULL;
    }
    st = ehss_state_of(s);
    if (st == NULL) {
        ehss_log(inst, fmi3Error, "%s: %p is not a live FMU state of %s (freed already, or taken "
                 "from another FMU)", fn, s, ehss_model_name());
        return NULL;
    }
    return st;
}

/* Register the real state r as a new handle (or put it into `reuse`); fmi3Error if out of
   memory. */
static fmi3Status ehss_store_state(ehss_instance *inst, const char *fn, ehss_fmustate *reuse,
                                   void *r, int mode, int cs, fmi3FMUState *s)
{
    ehss_fmustate *h;
    if (reuse != NULL) {
        void *old = reuse->real;
        if (old != NULL && reuse->owner->mode != EHSS_FATAL)
            real.fmi3FreeFMUState(reuse->owner->real, &old);
        reuse->owner = inst;
        reuse->real = r;
        reuse->mode = mode;
        reuse->cs = cs;
        return fmi3OK;
    }
    h = calloc(1, sizeof *h);
    if (h == NULL) {
        real.fmi3FreeFMUState(inst->real, &r);
        ehss_log(inst, fmi3Error, "%s: out of memory", fn);
        return ehss_error_state(inst);
    }
    h->h.magic = EHSS_STATE_MAGIC;
    h->owner = inst;
    h->real = r;
    h->mode = mode;
    h->cs = cs;
    ehss_register(&ehss_states, &h->h);
    *s = h;
    return fmi3OK;
}

EHSS_EXPORT fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *s)
{
    fmi3Status st, st2;
    ehss_fmustate *reuse = NULL;
    void *r = NULL;
    EHSS_BEGIN("fmi3GetFMUState", EHSS_STATE_MODES);
    EHSS_NONNULL("fmi3GetFMUState", s, "the FMUState pointer");
    if (*s != NULL) { /* a previously returned state to overwrite */
        reuse = ehss_checked_state(inst, "fmi3GetFMUState", *s);
        if (reuse == NULL) return ehss_error_state(inst);
    }
    EHSS_FORWARD_CALL(inst, "fmi3GetFMUState", st, real.fmi3GetFMUState(inst->real, &r));
    if (st > fmi3Warning || r == NULL || r == ehss_py_none) {
        if (r != NULL && st != fmi3Fatal) real.fmi3FreeFMUState(inst->real, &r);
        EHSS_RETURN(st > fmi3Warning ? st : ehss_error_state(inst));
    }
    st2 = ehss_store_state(inst, "fmi3GetFMUState", reuse, r, inst->mode, inst->cs, s);
    EHSS_RETURN(st2 != fmi3OK ? st2 : st);
}

EHSS_EXPORT fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState s)
{
    fmi3Status st;
    ehss_fmustate *h;
    EHSS_BEGIN("fmi3SetFMUState", EHSS_STATE_MODES);
    h = ehss_checked_state(inst, "fmi3SetFMUState", s);
    if (h == NULL) return ehss_error_state(inst);
    if (h->mode < 0 || h->mode > EHSS_TERMINATED) {
        ehss_log(inst, fmi3Error, "fmi3SetFMUState: the state was taken in state %s and cannot be "
                 "restored", h->mode >= 0 && h->mode <= EHSS_FATAL ? ehss_mode_names[h->mode] : "?");
        return ehss_error_state(inst);
    }
    if (h->cs != inst->cs) {
        ehss_log(inst, fmi3Error, "fmi3SetFMUState: the state was taken from a %s instance; this "
                 "one is %s", ehss_interface_name(h->cs), ehss_interface_name(inst->cs));
        return ehss_error_state(inst);
    }
    EHSS_FORWARD_CALL(inst, "fmi3SetFMUState", st, real.fmi3SetFMUState(inst->real, h->real));
    if (st <= fmi3Warning) inst->mode = h->mode;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *s)
{
    ehss_fmustate *h;
    EHSS_BEGIN("fmi3FreeFMUState", EHSS_STATE_MODES);
    EHSS_NONNULL("fmi3FreeFMUState", s, "the FMUState pointer");
    if (*s == NULL) return fmi3OK; /* nothing to free */
    h = ehss_checked_state(inst, "fmi3FreeFMUState", *s);
    if (h == NULL) return ehss_error_state(inst);
    ehss_release_state(h);
    *s = NULL;
    EHSS_RETURN(fmi3OK);
}

EHSS_EXPORT fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState s, size_t *n)
{
    fmi3Status st;
    ehss_fmustate *h;
    size_t inner = 0;
    EHSS_BEGIN("fmi3SerializedFMUStateSize", EHSS_STATE_MODES);
    EHSS_NONNULL("fmi3SerializedFMUStateSize", n, "size");
    h = ehss_checked_state(inst, "fmi3SerializedFMUStateSize", s);
    if (h == NULL) return ehss_error_state(inst);
    EHSS_FORWARD_CALL(inst, "fmi3SerializedFMUStateSize", st,
                      real.fmi3SerializedFMUStateSize(inst->real, h->real, &inner));
    if (st <= fmi3Warning) *n = inner + EHSS_SERIAL_HEADER;
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState s, fmi3Byte b[],
                                             size_t n)
{
    fmi3Status st;
    ehss_fmustate *h;
    size_t inner = 0;
    EHSS_BEGIN("fmi3SerializeFMUState", EHSS_STATE_MODES);
    h = ehss_checked_state(inst, "fmi3SerializeFMUState", s);
    if (h == NULL) return ehss_error_state(inst);
    EHSS_NONNULL("fmi3SerializeFMUState", b, "the byte array");
    EHSS_FORWARD_CALL(inst, "fmi3SerializeFMUState", st,
                      real.fmi3SerializedFMUStateSize(inst->real, h->real, &inner));
    if (st > fmi3Warning) EHSS_RETURN(st);
    if (n != inner + EHSS_SERIAL_HEADER) {
        ehss_log(inst, fmi3Error, "fmi3SerializeFMUState: size = %zu but the state has %zu bytes "
                 "(fmi3SerializedFMUStateSize)", n, inner + EHSS_SERIAL_HEADER);
        EHSS_RETURN(ehss_error_state(inst));
    }
    memcpy(b, EHSS_SERIAL_MAGIC, 8);
    b[8] = (fmi3Byte)h->mode;
    b[9] = (fmi3Byte)h->cs;
    EHSS_FORWARD_CALL(inst, "fmi3SerializeFMUState", st,
                      real.fmi3SerializeFMUState(inst->real, h->real, b + EHSS_SERIAL_HEADER, inner));
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t n,
                                               fmi3FMUState *s)
{
    fmi3Status st, st2;
    ehss_fmustate *reuse = NULL;
    void *r = NULL;
    int mode, cs;
    EHSS_BEGIN("fmi3DeserializeFMUState", EHSS_STATE_MODES);
    EHSS_NONNULL("fmi3DeserializeFMUState", s, "the FMUState pointer");
    if (b == NULL && n > 0) EHSS_NONNULL("fmi3DeserializeFMUState", b, "the byte array");
    if (n < EHSS_SERIAL_HEADER || memcmp(b, EHSS_SERIAL_MAGIC, 8) != 0 ||
        (mode = b[8]) > EHSS_TERMINATED || (cs = b[9]) > 1) {
        ehss_log(inst, fmi3Error, "fmi3DeserializeFMUState: the %zu bytes are not an FMU state "
                 "serialized by %s (no ehss-fmi FMI 3.0 state header)", n, ehss_model_name());
        return ehss_error_state(inst);
    }
    if (*s != NULL) {
        reuse = ehss_checked_state(inst, "fmi3DeserializeFMUState", *s);
        if (reuse == NULL) return ehss_error_state(inst);
    }
    EHSS_FORWARD_CALL(inst, "fmi3DeserializeFMUState", st,
                      real.fmi3DeserializeFMUState(inst->real, b + EHSS_SERIAL_HEADER,
                                                   n - EHSS_SERIAL_HEADER, &r));
    if (st <= fmi3Warning && (r == NULL || r == ehss_py_none)) {
        /* the FMU's runtime rejected the bytes */
        ehss_log(inst, fmi3Error, "fmi3DeserializeFMUState: the %zu bytes are not a valid FMU "
                 "state of %s", n, ehss_model_name());
        st = ehss_error_state(inst);
    }
    if (st > fmi3Warning) {
        if (r != NULL && st != fmi3Fatal) real.fmi3FreeFMUState(inst->real, &r);
        EHSS_RETURN(st);
    }
    st2 = ehss_store_state(inst, "fmi3DeserializeFMUState", reuse, r, mode, cs, s);
    EHSS_RETURN(st2 != fmi3OK ? st2 : st);
}

/* ---- model exchange ------------------------------------------------------------ */
#define EHSS_ME_EVAL_MODES \
    (M(EHSS_INIT_MODE) | M(EHSS_EVENT_MODE) | M(EHSS_CT_MODE) | M(EHSS_TERMINATED) | M(EHSS_ERROR))

EHSS_EXPORT fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t)
{
    fmi3Status st;
    EHSS_BEGIN_ONLY("fmi3SetTime", M(EHSS_EVENT_MODE) | M(EHSS_CT_MODE), 0);
    if (!ehss_finite(t)) {
        ehss_log(inst, fmi3Error, "fmi3SetTime: time = %g is not finite", t);
        return ehss_error_state(inst);
    }
    EHSS_FORWARD_CALL(inst, "fmi3SetTime", st, real.fmi3SetTime(inst->real, t));
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n)
{
    fmi3Status st;
    EHSS_BEGIN_ONLY("fmi3SetContinuousStates", M(EHSS_CT_MODE), 0);
    if (ehss_check_states(inst, "fmi3SetContinuousStates", x, n, "nContinuousStates",
                          "continuous_states") != fmi3OK)
        return ehss_error_state(inst);
    EHSS_FORWARD_CALL(inst, "fmi3SetContinuousStates", st,
                      real.fmi3SetContinuousStates(inst->real, x, n));
    EHSS_RETURN(st);
}

#define EHSS_ME_ARRAY(fname, what, key)                                                        \
    EHSS_EXPORT fmi3Status fname(fmi3Instance c, fmi3Float64 a[], size_t n)                    \
    {                                                                                          \
        fmi3Status st;                                                                         \
        EHSS_BEGIN_ONLY(#fname, EHSS_ME_EVAL_MODES, 0);                                        \
        if (ehss_check_states(inst, #fname, a, n, what, key) != fmi3OK) return ehss_error_state(inst);      \
        if (n == 0) return fmi3OK;                                                             \
        EHSS_FORWARD_CALL(inst, #fname, st, real.fname(inst->real, a, n));                     \
        EHSS_RETURN(st);                                                                       \
    }
EHSS_ME_ARRAY(fmi3GetContinuousStateDerivatives, "nContinuousStates", "continuous_states")
EHSS_ME_ARRAY(fmi3GetContinuousStates, "nContinuousStates", "continuous_states")
EHSS_ME_ARRAY(fmi3GetNominalsOfContinuousStates, "nContinuousStates", "continuous_states")
EHSS_ME_ARRAY(fmi3GetEventIndicators, "nEventIndicators", "event_indicators")

#define EHSS_COUNT(fname)                                                                      \
    EHSS_EXPORT fmi3Status fname(fmi3Instance c, size_t *n)                                    \
    {                                                                                          \
        fmi3Status st;                                                                         \
        EHSS_BEGIN(#fname, EHSS_ANY_BUT_FATAL);                                                \
        EHSS_NONNULL(#fname, n, "the size pointer");                                           \
        EHSS_FORWARD_CALL(inst, #fname, st, real.fname(inst->real, n));                        \
        EHSS_RETURN(st);                                                                       \
    }
EHSS_COUNT(fmi3GetNumberOfContinuousStates)
EHSS_COUNT(fmi3GetNumberOfEventIndicators)

EHSS_EXPORT fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *needUpdate,
                                                fmi3Boolean *terminate,
                                                fmi3Boolean *nominalsChanged,
                                                fmi3Boolean *valuesChanged,
                                                fmi3Boolean *nextDefined, fmi3Float64 *next)
{
    fmi3Status st;
    EHSS_BEGIN("fmi3UpdateDiscreteStates", M(EHSS_EVENT_MODE));
    if (!needUpdate || !terminate || !nominalsChanged || !valuesChanged || !nextDefined || !next) {
        ehss_log(inst, fmi3Error, "fmi3UpdateDiscreteStates: an output pointer is NULL");
        return ehss_error_state(inst);
    }
    *needUpdate = *terminate = *nominalsChanged = *valuesChanged = *nextDefined = false;
    *next = 0.0;
    EHSS_FORWARD_CALL(inst, "fmi3UpdateDiscreteStates", st,
                      real.fmi3UpdateDiscreteStates(inst->real, needUpdate, terminate,
                                                    nominalsChanged, valuesChanged, nextDefined,
                                                    next));
    EHSS_RETURN(st);
}

EHSS_EXPORT fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetPrior,
                                                   fmi3Boolean *enterEventMode,
                                                   fmi3Boolean *terminate)
{
    (void)noSetPrior;
    EHSS_BEGIN_ONLY("fmi3CompletedIntegratorStep", M(EHSS_CT_MODE), 0);
    if (enterEventMode == NULL || terminate == NULL) {
        ehss_log(inst, fmi3Error, "fmi3CompletedIntegratorStep: an output pointer is NULL");
        return ehss_error_state(inst);
    }
    /* no step events and no event indicators (needsCompletedIntegratorStep = false) */
    *enterEventMode = false;
    *terminate = false;
    return fmi3OK;
}

/* ---- co-simulation ------------------------------------------------------------- */
EHSS_EXPORT fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h,
                                  fmi3Boolean noSetPrior, fmi3Boolean *eventHandlingNeeded,
                                  fmi3Boolean *terminate, fmi3Boolean *earlyReturn,
                                  fmi3Float64 *lastSuccessfulTime)
{
    fmi3Status st;
    EHSS_BEGIN_ONLY("fmi3DoStep", M(EHSS_STEP_MODE), 1);
    if (!eventHandlingNeeded || !terminate || !earlyReturn || !lastSuccessfulTime) {
        ehss_log(inst, fmi3Error, "fmi3DoStep: an output pointer is NULL");
        return ehss_error_state(inst);
    }
    *eventHandlingNeeded = *terminate = *earlyReturn = false;
    *lastSuccessfulTime = t;
    EHSS_FORWARD_CALL(inst, "fmi3DoStep", st,
                      real.fmi3DoStep(inst->real, t, h, noSetPrior, eventHandlingNeeded,
                                      terminate, earlyReturn, lastSuccessfulTime));
    if (st > fmi3OK) *lastSuccessfulTime = t; /* a rejected step leaves the FMU at t */
    EHSS_RETURN(st);
}

/* ---- what the FMUs do not provide ------------------------------------------------ */
static fmi3Status ehss_unsupported(fmi3Instance c, const char *fn, const char *why)
{
    EHSS_BEGIN(fn, EHSS_ANY_BUT_FATAL);
    ehss_log(inst, fmi3Error, "%s: not supported by %s (%s)", fn, ehss_model_name(), why);
    return ehss_error_state(inst);
}

EHSS_EXPORT fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[],
                                                size_t nvr, const fmi3Int32 o[], fmi3Float64 v[],
                                                size_t nv)
{
    (void)vr; (void)nvr; (void)o; (void)v; (void)nv;
    return ehss_unsupported(c, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder = 0");
}

EHSS_EXPORT fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference u[],
                                                    size_t nu, const fmi3ValueReference k[],
                                                    size_t nk, const fmi3Float64 seed[],
                                                    size_t ns, fmi3Float64 sens[], size_t nsens)
{
    (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens;
    return ehss_unsupported(c, "fmi3GetDirectionalDerivative",
                            "providesDirectionalDerivatives = false");
}

EHSS_EXPORT fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference u[],
                                                size_t nu, const fmi3ValueReference k[],
                                                size_t nk, const fmi3Float64 seed[], size_t ns,
                                                fmi3Float64 sens[], size_t nsens)
{
    (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens;
    return ehss_unsupported(c, "fmi3GetAdjointDerivative", "providesAdjointDerivatives = false");
}

EHSS_EXPORT fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr,
                                                           size_t *n)
{
    (void)vr; (void)n;
    return ehss_unsupported(c, "fmi3GetNumberOfVariableDependencies",
                            "the dependencies are in modelDescription.xml, ModelStructure");
}

EHSS_EXPORT fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dep,
                                                   size_t ei[], fmi3ValueReference ind[],
                                                   size_t eii[], fmi3DependencyKind kinds[],
                                                   size_t n)
{
    (void)dep; (void)ei; (void)ind; (void)eii; (void)kinds; (void)n;
    return ehss_unsupported(c, "fmi3GetVariableDependencies",
                            "the dependencies are in modelDescription.xml, ModelStructure");
}

#define EHSS_NO_CLOCKS "no clocks"
EHSS_EXPORT fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[],
                                              size_t n, fmi3Float64 iv[],
                                              fmi3IntervalQualifier q[])
{
    (void)vr; (void)n; (void)iv; (void)q;
    return ehss_unsupported(c, "fmi3GetIntervalDecimal", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[],
                                               size_t n, fmi3UInt64 cnt[], fmi3UInt64 res[],
                                               fmi3IntervalQualifier q[])
{
    (void)vr; (void)n; (void)cnt; (void)res; (void)q;
    return ehss_unsupported(c, "fmi3GetIntervalFraction", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[],
                                           size_t n, fmi3Float64 sh[])
{
    (void)vr; (void)n; (void)sh;
    return ehss_unsupported(c, "fmi3GetShiftDecimal", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[],
                                            size_t n, fmi3UInt64 cnt[], fmi3UInt64 res[])
{
    (void)vr; (void)n; (void)cnt; (void)res;
    return ehss_unsupported(c, "fmi3GetShiftFraction", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[],
                                              size_t n, const fmi3Float64 iv[])
{
    (void)vr; (void)n; (void)iv;
    return ehss_unsupported(c, "fmi3SetIntervalDecimal", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[],
                                               size_t n, const fmi3UInt64 cnt[],
                                               const fmi3UInt64 res[])
{
    (void)vr; (void)n; (void)cnt; (void)res;
    return ehss_unsupported(c, "fmi3SetIntervalFraction", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[],
                                           size_t n, const fmi3Float64 sh[])
{
    (void)vr; (void)n; (void)sh;
    return ehss_unsupported(c, "fmi3SetShiftDecimal", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[],
                                            size_t n, const fmi3UInt64 cnt[],
                                            const fmi3UInt64 res[])
{
    (void)vr; (void)n; (void)cnt; (void)res;
    return ehss_unsupported(c, "fmi3SetShiftFraction", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c)
{
    return ehss_unsupported(c, "fmi3EvaluateDiscreteStates", EHSS_NO_CLOCKS);
}
EHSS_EXPORT fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clock,
                                                  fmi3Float64 t)
{
    (void)clock; (void)t;
    return ehss_unsupported(c, "fmi3ActivateModelPartition", "no ScheduledExecution interface");
}
