/* ehss-fmi test FMU kit: FMI 3.0 co-simulation entry points (see kit_core.h). */
#include "fmi3Functions.h"
#include "kit_core.h"

typedef struct { fmi3LogMessageCallback log; } Kit3Callbacks;

static void kit3_log(KitInstance *c, int status, const char *category, const char *message) {
    Kit3Callbacks cb;
    memcpy(&cb, c->cb, sizeof cb);
    if (cb.log) cb.log(KIT_FOREIGN_LOG_ENV ? (KIT_FOREIGN_LOG_ENV == 2 ? (void *)c : NULL) : c->env, (fmi3Status)status, category, message);
}

#define K3 ((KitInstance *)instance)
#define UNSUPPORTED(what) return (fmi3Status)KIT_FAIL(K3, "%s is not supported by this FMU", what)

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t n, const fmi3String cats[]) {
    (void)n; (void)cats;
    K3->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
                                          fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback log) {
    (void)token; (void)resources; (void)visible; (void)loggingOn;
    if (log) log(env, fmi3Error, "logStatusError", "model exchange is not supported");
    (void)name;
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                               fmi3ClockUpdateCallback cu, fmi3LockPreemptionCallback lp,
                                               fmi3UnlockPreemptionCallback up) {
    (void)name; (void)token; (void)resources; (void)visible; (void)loggingOn; (void)cu; (void)lp; (void)up;
    if (log) log(env, fmi3Error, "logStatusError", "scheduled execution is not supported");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference required[], size_t nRequired,
                                         fmi3InstanceEnvironment env, fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback update) {
    (void)resources; (void)visible; (void)required; (void)nRequired; (void)update;
    Kit3Callbacks cb = {log};
    if (eventModeUsed && !KIT_HAS_EVENT_MODE) {
        if (log) log(env, fmi3Error, "logStatusError", "eventModeUsed = true, but this FMU has no event mode (hasEventMode = false)");
        return NULL;
    }
    if (earlyReturnAllowed && !KIT_EARLY_RETURN) {
        if (log) log(env, fmi3Error, "logStatusError", "earlyReturnAllowed = true, but this FMU declares mightReturnEarlyFromDoStep = false");
        return NULL;
    }
    KitInstance *k = kit_new(name, token, env, &cb, sizeof cb, kit3_log, loggingOn);
    if (!k) return NULL;
    k->event_mode_used = eventModeUsed;
    k->early_return_allowed = earlyReturnAllowed;
    /* noted whenever the importer asks for either (and with logging on) */
    if (log && (eventModeUsed || earlyReturnAllowed || loggingOn)) {
        char msg[160];
        snprintf(msg, sizeof msg, "instantiated with eventModeUsed=%d earlyReturnAllowed=%d", (int)eventModeUsed, (int)earlyReturnAllowed);
        log(env, fmi3OK, "logEvents", msg);
    }
    return k;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (instance) kit_fault(K3, KP_FREE_INSTANCE, K3->time);
    kit_delete(K3);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean tolDefined, fmi3Float64 tol, fmi3Float64 start,
                                       fmi3Boolean stopDefined, fmi3Float64 stop) {
    (void)tolDefined; (void)tol;
    kit_set_time(K3, start);
    K3->stop_defined = stopDefined;
    K3->stop_time = stop;
    K3->state = ST_INITIALIZATION;
    kit_compute(K3);
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    kit_fault(K3, KP_INITIALIZE, K3->time);
    kit_compute(K3);
    K3->state = K3->event_mode_used ? ST_EVENT : ST_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    if (!K3->event_mode_used) return (fmi3Status)KIT_FAIL(K3, "fmi3EnterEventMode: the FMU was instantiated with eventModeUsed = false");
    K3->state = ST_EVENT;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    if (K3->state != ST_EVENT) return (fmi3Status)KIT_FAIL(K3, "fmi3EnterStepMode: not in event mode");
    K3->state = ST_STEP;
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *needUpdate, fmi3Boolean *terminate,
                                    fmi3Boolean *nominalsChanged, fmi3Boolean *valuesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    if (K3->state != ST_EVENT) return (fmi3Status)KIT_FAIL(K3, "fmi3UpdateDiscreteStates: not in event mode");
    kit_compute(K3);
    kit_log(K3, KIT_OK, "logEvents", "updateDiscreteStates at t=%.17g", K3->time);
    *needUpdate = fmi3False; *terminate = fmi3False; *nominalsChanged = fmi3False; *valuesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False; *nextEventTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    kit_fault(K3, KP_TERMINATE, K3->time);
    K3->state = ST_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) { kit_reset_values(K3); K3->state = ST_INSTANTIATED; return fmi3OK; }

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    if (K3->state != ST_INSTANTIATED) return (fmi3Status)KIT_FAIL(K3, "fmi3EnterConfigurationMode: only after instantiation");
    K3->state = ST_CONFIGURATION;
    return fmi3OK;
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    if (K3->state != ST_CONFIGURATION) return (fmi3Status)KIT_FAIL(K3, "fmi3ExitConfigurationMode: not in configuration mode");
    K3->state = ST_INSTANTIATED;
    return fmi3OK;
}

/* Numeric get/set: every element of every variable, in order; nValues must match. */
#define KIT3_GET(FN, CT, KIND, ALT, FIELD)                                                                         \
    fmi3Status FN(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, CT values[], size_t nValues) { \
        size_t m = 0;                                                                                              \
        for (size_t i = 0; i < nvr; i++) {                                                                         \
            if (kit_check_get(K3, vr[i], KIND, ALT, #FN)) return fmi3Error;                                        \
            const KitVar *v = &KIT_VARS[vr[i]];                                                                    \
            size_t n = kit_size(K3, v);                                                                            \
            if (m + n > nValues) break;                                                                            \
            for (size_t j = 0; j < n; j++) values[m++] = (CT)K3->slots[v->offset + j].v.FIELD;                    \
        }                                                                                                          \
        size_t want = 0;                                                                                           \
        for (size_t i = 0; i < nvr; i++) want += kit_size(K3, &KIT_VARS[vr[i]]);                                   \
        if (want != nValues) return (fmi3Status)KIT_FAIL(K3, "%s: expected nValues = %zu but was %zu", #FN, want, nValues); \
        return fmi3OK;                                                                                             \
    }

#define KIT3_SET(FN, CT, KIND, ALT, STORE)                                                                               \
    fmi3Status FN(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const CT values[], size_t nValues) { \
        size_t want = 0, m = 0;                                                                                          \
        for (size_t i = 0; i < nvr; i++) {                                                                               \
            if (kit_check_set(K3, vr[i], KIND, ALT, #FN)) return fmi3Error;                                              \
            want += kit_size(K3, &KIT_VARS[vr[i]]);                                                                      \
        }                                                                                                                \
        if (want != nValues) return (fmi3Status)KIT_FAIL(K3, "%s: expected nValues = %zu but was %zu", #FN, want, nValues); \
        for (size_t i = 0; i < nvr; i++) {                                                                               \
            const KitVar *v = &KIT_VARS[vr[i]];                                                                          \
            size_t n = kit_size(K3, v);                                                                                  \
            if (v->settable == S_STRUCTURAL) {                                                                           \
                uint64_t size = (uint64_t)values[m];                                                                     \
                for (int u = 0; u < KIT_NVARS; u++)                                                                      \
                    if (KIT_VARS[u].size_vr == (int)vr[i] && size > (uint64_t)KIT_VARS[u].max_size)                     \
                        return (fmi3Status)KIT_FAIL(K3, "%s: %s = %llu exceeds the largest size %d of %s", #FN, v->name, \
                                                    (unsigned long long)size, KIT_VARS[u].max_size, KIT_VARS[u].name);   \
            }                                                                                                            \
            for (size_t j = 0; j < n; j++) { KitSlot *s = &K3->slots[v->offset + j]; CT x = values[m++]; STORE; }        \
        }                                                                                                                \
        kit_compute(K3);                                                                                                 \
        return fmi3OK;                                                                                                   \
    }

KIT3_GET(fmi3GetFloat32, fmi3Float32, K_F32, K_F32, d)
KIT3_GET(fmi3GetFloat64, fmi3Float64, K_F64, K_F64, d)
KIT3_GET(fmi3GetInt8, fmi3Int8, K_I8, K_I8, i)
KIT3_GET(fmi3GetUInt8, fmi3UInt8, K_U8, K_U8, u)
KIT3_GET(fmi3GetInt16, fmi3Int16, K_I16, K_I16, i)
KIT3_GET(fmi3GetUInt16, fmi3UInt16, K_U16, K_U16, u)
KIT3_GET(fmi3GetInt32, fmi3Int32, K_I32, K_I32, i)
KIT3_GET(fmi3GetUInt32, fmi3UInt32, K_U32, K_U32, u)
KIT3_GET(fmi3GetInt64, fmi3Int64, K_I64, K_ENUM, i)
KIT3_GET(fmi3GetUInt64, fmi3UInt64, K_U64, K_U64, u)
KIT3_GET(fmi3GetBoolean, fmi3Boolean, K_BOOL, K_BOOL, i)

KIT3_SET(fmi3SetFloat32, fmi3Float32, K_F32, K_F32, s->v.d = (double)x)
KIT3_SET(fmi3SetFloat64, fmi3Float64, K_F64, K_F64, s->v.d = x)
KIT3_SET(fmi3SetInt8, fmi3Int8, K_I8, K_I8, s->v.i = x)
KIT3_SET(fmi3SetUInt8, fmi3UInt8, K_U8, K_U8, s->v.u = x)
KIT3_SET(fmi3SetInt16, fmi3Int16, K_I16, K_I16, s->v.i = x)
KIT3_SET(fmi3SetUInt16, fmi3UInt16, K_U16, K_U16, s->v.u = x)
KIT3_SET(fmi3SetInt32, fmi3Int32, K_I32, K_I32, s->v.i = x)
KIT3_SET(fmi3SetUInt32, fmi3UInt32, K_U32, K_U32, s->v.u = x)
KIT3_SET(fmi3SetInt64, fmi3Int64, K_I64, K_ENUM, s->v.i = x)
KIT3_SET(fmi3SetUInt64, fmi3UInt64, K_U64, K_U64, s->v.u = x)
KIT3_SET(fmi3SetBoolean, fmi3Boolean, K_BOOL, K_BOOL, s->v.i = x ? 1 : 0)

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3String values[], size_t nValues) {
    size_t m = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (kit_check_get(K3, vr[i], K_STR, K_STR, "fmi3GetString")) return fmi3Error;
        const KitVar *v = &KIT_VARS[vr[i]];
        for (size_t j = 0; j < kit_size(K3, v); j++) {
            if (m >= nValues) return (fmi3Status)KIT_FAIL(K3, "fmi3GetString: nValues = %zu is too small", nValues);
            const char *p = K3->slots[v->offset + j].p;
            values[m++] = p ? p : "";
        }
    }
    if (m != nValues) return (fmi3Status)KIT_FAIL(K3, "fmi3GetString: expected nValues = %zu but was %zu", m, nValues);
    return fmi3OK;
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3String values[], size_t nValues) {
    size_t m = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (kit_check_set(K3, vr[i], K_STR, K_STR, "fmi3SetString")) return fmi3Error;
        m += kit_size(K3, &KIT_VARS[vr[i]]);
    }
    if (m != nValues) return (fmi3Status)KIT_FAIL(K3, "fmi3SetString: expected nValues = %zu but was %zu", m, nValues);
    m = 0;
    for (size_t i = 0; i < nvr; i++) {
        const KitVar *v = &KIT_VARS[vr[i]];
        for (size_t j = 0; j < kit_size(K3, v); j++, m++) {
            KitSlot *s = &K3->slots[v->offset + j];
            free(s->p);
            s->p = kit_memdup(values[m] ? values[m] : "", values[m] ? strlen(values[m]) : 0);
        }
    }
    kit_compute(K3);
    return fmi3OK;
}

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t sizes[], fmi3Binary values[], size_t nValues) {
    size_t m = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (kit_check_get(K3, vr[i], K_BIN, K_BIN, "fmi3GetBinary")) return fmi3Error;
        const KitVar *v = &KIT_VARS[vr[i]];
        for (size_t j = 0; j < kit_size(K3, v); j++) {
            if (m >= nValues) return (fmi3Status)KIT_FAIL(K3, "fmi3GetBinary: nValues = %zu is too small", nValues);
            const KitSlot *s = &K3->slots[v->offset + j];
            values[m] = (fmi3Binary)(s->p ? s->p : "");
            sizes[m++] = s->p ? s->n : 0;
        }
    }
    if (m != nValues) return (fmi3Status)KIT_FAIL(K3, "fmi3GetBinary: expected nValues = %zu but was %zu", m, nValues);
    return fmi3OK;
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t sizes[], const fmi3Binary values[], size_t nValues) {
    size_t m = 0;
    for (size_t i = 0; i < nvr; i++) {
        if (kit_check_set(K3, vr[i], K_BIN, K_BIN, "fmi3SetBinary")) return fmi3Error;
        m += kit_size(K3, &KIT_VARS[vr[i]]);
    }
    if (m != nValues) return (fmi3Status)KIT_FAIL(K3, "fmi3SetBinary: expected nValues = %zu but was %zu", m, nValues);
    m = 0;
    for (size_t i = 0; i < nvr; i++) {
        const KitVar *v = &KIT_VARS[vr[i]];
        for (size_t j = 0; j < kit_size(K3, v); j++, m++) {
            KitSlot *s = &K3->slots[v->offset + j];
            free(s->p);
            s->p = kit_memdup(values[m], sizes[m]);
            s->n = sizes[m];
        }
    }
    kit_compute(K3);
    return fmi3OK;
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr; (void)nvr; (void)values; UNSUPPORTED("fmi3GetClock");
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr; (void)nvr; (void)values; UNSUPPORTED("fmi3SetClock");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr, size_t *n) {
    (void)vr; (void)n; UNSUPPORTED("fmi3GetNumberOfVariableDependencies");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dep, size_t e1[], fmi3ValueReference ind[],
                                       size_t e2[], fmi3DependencyKind kinds[], size_t n) {
    (void)dep; (void)e1; (void)ind; (void)e2; (void)kinds; (void)n; UNSUPPORTED("fmi3GetVariableDependencies");
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state) { return (fmi3Status)kit_get_state(K3, state); }
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) { return (fmi3Status)kit_set_state(K3, state); }
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state) { return (fmi3Status)kit_free_state(K3, state); }
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState s, size_t *n) { (void)s; (void)n; UNSUPPORTED("FMU state serialization"); }
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState s, fmi3Byte b[], size_t n) { (void)s; (void)b; (void)n; UNSUPPORTED("FMU state serialization"); }
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte b[], size_t n, fmi3FMUState *s) { (void)s; (void)b; (void)n; UNSUPPORTED("FMU state serialization"); }

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[],
                                        size_t nk, const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens) {
    (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens; UNSUPPORTED("fmi3GetDirectionalDerivative");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[],
                                    size_t nk, const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens) {
    (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens; UNSUPPORTED("fmi3GetAdjointDerivative");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 iv[], fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)iv; (void)q; UNSUPPORTED("fmi3GetIntervalDecimal");
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3UInt64 c[], fmi3UInt64 r[], fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)c; (void)r; (void)q; UNSUPPORTED("fmi3GetIntervalFraction");
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s; UNSUPPORTED("fmi3GetShiftDecimal");
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3UInt64 c[], fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; UNSUPPORTED("fmi3GetShiftFraction");
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 iv[]) {
    (void)vr; (void)n; (void)iv; UNSUPPORTED("fmi3SetIntervalDecimal");
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 c[], const fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; UNSUPPORTED("fmi3SetIntervalFraction");
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s; UNSUPPORTED("fmi3SetShiftDecimal");
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 c[], const fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; UNSUPPORTED("fmi3SetShiftFraction");
}
fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { kit_compute(K3); return fmi3OK; }

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { UNSUPPORTED("model exchange"); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean a, fmi3Boolean *b, fmi3Boolean *c) { (void)a; (void)b; (void)c; UNSUPPORTED("model exchange"); }
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 t) { (void)t; UNSUPPORTED("model exchange"); }
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t n) { (void)x; (void)n; UNSUPPORTED("model exchange"); }
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 x[], size_t n) { (void)x; (void)n; UNSUPPORTED("model exchange"); }
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 x[], size_t n) { (void)x; (void)n; UNSUPPORTED("model exchange"); }
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t n) { (void)x; (void)n; UNSUPPORTED("model exchange"); }
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t n) { (void)x; (void)n; UNSUPPORTED("model exchange"); }
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) { *n = 0; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) { *n = 0; return fmi3OK; }

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t n) {
    (void)vr; (void)nvr; (void)orders; (void)values; (void)n; UNSUPPORTED("fmi3GetOutputDerivatives");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    (void)noSetPrior;
    int early = 0, status;
    kit_fault(K3, KP_DO_STEP, t);
    K3->calls++;
    /* KIT_EARLY_EVERY: every n-th doStep returns early, half way (only if allowed) */
    if (K3->early_return_allowed && KIT_EARLY_EVERY > 0 && K3->calls % KIT_EARLY_EVERY == 0) {
        early = 1;
        status = kit_do_step(K3, t, h / 2, 0);
        kit_log(K3, KIT_OK, "logEvents", "returned early at t=%.17g (asked for %.17g)", K3->time, t + h);
    } else {
        status = kit_do_step(K3, t, h, 0);
    }
    if (eventHandlingNeeded) {
        /* KIT_EVENT_EVERY: an event after every n-th doStep (only with event mode) */
        *eventHandlingNeeded = K3->event_mode_used && KIT_EVENT_EVERY > 0 && K3->calls % KIT_EVENT_EVERY == 0;
    }
    if (terminateSimulation) *terminateSimulation = K3->terminated ? fmi3True : fmi3False;
    if (earlyReturn) *earlyReturn = early ? fmi3True : fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = K3->time;
    return (fmi3Status)status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clock, fmi3Float64 t) {
    (void)clock; (void)t; UNSUPPORTED("scheduled execution");
}
