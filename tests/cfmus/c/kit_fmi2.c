/* ehss-fmi test FMU kit: FMI 2.0 co-simulation entry points (see kit_core.h). */
#include "fmi2Functions.h"
#include "kit_core.h"

static void kit2_log(KitInstance *c, int status, const char *category, const char *message) {
    fmi2CallbackFunctions cb;
    memcpy(&cb, c->cb, sizeof cb);
    if (!cb.logger) return;
    if (KIT_FOREIGN_LOG_ENV)  /* as 20-sim's FMUs: not the environment nor the name it was given */
        cb.logger(KIT_FOREIGN_LOG_ENV == 2 ? (fmi2ComponentEnvironment)c : NULL, "kit-model", (fmi2Status)status,
                  category, "%s", message);
    else
        cb.logger(cb.componentEnvironment, c->name, (fmi2Status)status, category, "%s", message);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n, const fmi2String cats[]) {
    (void)n; (void)cats;
    ((KitInstance *)c)->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)resources; (void)visible;
    if (type != fmi2CoSimulation) {
        if (functions && functions->logger)
            functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError", "%s: only co-simulation is supported", name);
        return NULL;
    }
    KitInstance *k = kit_new(name, guid, functions ? functions->componentEnvironment : NULL,
                             functions, sizeof *functions, kit2_log, loggingOn);
    if (k) kit_log(k, KIT_OK, "logAll", "instantiated %s (FMI 2.0 co-simulation)", k->name);
    return k;
}

void fmi2FreeInstance(fmi2Component c) {
    if (c) kit_fault((KitInstance *)c, KP_FREE_INSTANCE, ((KitInstance *)c)->time);
    kit_delete((KitInstance *)c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol;
    kit_set_time((KitInstance *)c, start);
    ((KitInstance *)c)->stop_defined = stopDefined;
    ((KitInstance *)c)->stop_time = stop;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { ((KitInstance *)c)->state = ST_INITIALIZATION; return fmi2OK; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    KitInstance *k = (KitInstance *)c;
    kit_fault(k, KP_INITIALIZE, k->time);
    kit_compute(k);
    k->state = ST_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    kit_fault((KitInstance *)c, KP_TERMINATE, ((KitInstance *)c)->time);
    ((KitInstance *)c)->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    KitInstance *k = (KitInstance *)c;
    kit_reset_values(k);
    k->state = ST_INSTANTIATED;
    return fmi2OK;
}

#define KIT2_GET(FN, CT, KIND, ALT, EXPR)                                                      \
    fmi2Status FN(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, CT value[]) {    \
        KitInstance *k = (KitInstance *)c;                                                     \
        for (size_t i = 0; i < nvr; i++) {                                                     \
            if (kit_check_get(k, vr[i], KIND, ALT, #FN)) return fmi2Error;                     \
            const KitSlot *s = &k->slots[KIT_VARS[vr[i]].offset];                              \
            value[i] = (CT)(EXPR);                                                             \
        }                                                                                      \
        return fmi2OK;                                                                         \
    }

KIT2_GET(fmi2GetReal, fmi2Real, K_F64, K_F64, s->v.d)
KIT2_GET(fmi2GetInteger, fmi2Integer, K_I32, K_ENUM, s->v.i)
KIT2_GET(fmi2GetBoolean, fmi2Boolean, K_BOOL, K_BOOL, s->v.i != 0)
KIT2_GET(fmi2GetString, fmi2String, K_STR, K_STR, s->p ? s->p : "")

#define KIT2_SET(FN, CT, KIND, ALT, STORE)                                                            \
    fmi2Status FN(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const CT value[]) {     \
        KitInstance *k = (KitInstance *)c;                                                            \
        for (size_t i = 0; i < nvr; i++) {                                                            \
            if (kit_check_set(k, vr[i], KIND, ALT, #FN)) return fmi2Error;                            \
            KitSlot *s = &k->slots[KIT_VARS[vr[i]].offset];                                           \
            STORE;                                                                                    \
        }                                                                                             \
        kit_compute(k);                                                                               \
        return fmi2OK;                                                                                \
    }

KIT2_SET(fmi2SetReal, fmi2Real, K_F64, K_F64, s->v.d = value[i])
KIT2_SET(fmi2SetInteger, fmi2Integer, K_I32, K_ENUM, s->v.i = value[i])
KIT2_SET(fmi2SetBoolean, fmi2Boolean, K_BOOL, K_BOOL, s->v.i = value[i] != 0)
KIT2_SET(fmi2SetString, fmi2String, K_STR, K_STR,
         free(s->p); s->p = kit_memdup(value[i] ? value[i] : "", value[i] ? strlen(value[i]) : 0))

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) { return (fmi2Status)kit_get_state((KitInstance *)c, state); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) { return (fmi2Status)kit_set_state((KitInstance *)c, state); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) { return (fmi2Status)kit_free_state((KitInstance *)c, state); }

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    (void)s; (void)n;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "serialization of the FMU state is not supported");
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    (void)s; (void)b; (void)n;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "serialization of the FMU state is not supported");
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) {
    (void)s; (void)b; (void)n;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "serialization of the FMU state is not supported");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference k[], size_t nk, const fmi2Real dk[], fmi2Real du[]) {
    (void)u; (void)nu; (void)k; (void)nk; (void)dk; (void)du;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "directional derivatives are not provided");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "input derivatives are not supported");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "output derivatives are not provided");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    (void)noSetPrior;
    kit_fault((KitInstance *)c, KP_DO_STEP, t);
    return (fmi2Status)kit_do_step((KitInstance *)c, t, h, 1);
}

fmi2Status fmi2CancelStep(fmi2Component c) { return (fmi2Status)KIT_FAIL((KitInstance *)c, "fmi2CancelStep: no asynchronous step"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)s; (void)v;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "fmi2GetStatus: not provided");
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (s == fmi2LastSuccessfulTime) { *v = ((KitInstance *)c)->time; return fmi2OK; }
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "fmi2GetRealStatus: not provided");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)s; (void)v;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "fmi2GetIntegerStatus: not provided");
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    if (s == fmi2Terminated) { *v = ((KitInstance *)c)->terminated ? fmi2True : fmi2False; return fmi2OK; }
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "fmi2GetBooleanStatus: not provided");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)s; (void)v;
    return (fmi2Status)KIT_FAIL((KitInstance *)c, "fmi2GetStringStatus: not provided");
}
