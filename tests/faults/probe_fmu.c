/* ehss-fmi fault probes: an FMI 2.0 co-simulation FMU that sends back what an untrusted
 * FMU may send (our own code, built at test time against FMPy's FMI headers by
 * tests/faults/probe_fmus.py).
 *
 * Outputs (Real): x, x_ref, u, P_L, F_L, s follow a 1 mm step response
 *   x = 1e-3 (1 - exp(-t / 0.02)), x_ref = 1e-3, u = 0.02 exp(-t / 0.02) cos(200 t),
 *   P_L = 1e8 x, F_L = 1e6 x, s = x_ref - x,
 * except that from t >= bad_from the outputs selected by the bit mask bad_outputs
 * (1 x, 2 x_ref, 4 u, 8 P_L, 16 F_L, 32 s) are: bad_kind 1 nan, 2 +inf, 3 -inf,
 * 4 +-1e308 alternating per step (differences overflow).
 * Every warn_every-th doStep logs a warning of warn_bytes characters (the step number
 * in it when warn_distinct; ESC colour, OSC title and CR sequences in it when escapes)
 * and returns fmi2Warning. The fail_step-th doStep (0: none) logs an error (with the
 * escape sequences when escapes) and returns fmi2Error.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

enum { VR_X, VR_XREF, VR_U, VR_PL, VR_FL, VR_S, VR_BAD_KIND, VR_BAD_FROM, VR_WARN_EVERY,
       VR_WARN_BYTES, VR_WARN_DISTINCT, VR_ESCAPES, VR_BAD_OUTPUTS, VR_FAIL_STEP, NVR };

typedef struct {
    double r[NVR];
    int i[NVR];
    double time;
    long steps;
    char name[128];
    fmi2CallbackFunctions cb;
} Probe;

static void outputs(Probe *p) {
    double t = p->time;
    double x = 1e-3 * (1.0 - exp(-t / 0.02));
    double value[6] = {x, 1e-3, 0.02 * exp(-t / 0.02) * cos(200.0 * t), 1e8 * x, 1e6 * x, 1e-3 - x};
    int kind = p->i[VR_BAD_KIND];
    for (int k = 0; k < 6; k++) {
        if (kind && t >= p->r[VR_BAD_FROM] - 1e-12 && (p->i[VR_BAD_OUTPUTS] & (1 << k))) {
            if (kind == 1) value[k] = NAN;
            else if (kind == 2) value[k] = INFINITY;
            else if (kind == 3) value[k] = -INFINITY;
            else value[k] = (p->steps % 2 ? -1e308 : 1e308);
        }
        p->r[k] = value[k];
    }
}

#define ESCAPES(p) ((p)->i[VR_ESCAPES] ? " \x1b[31mred\x1b[0m \x1b]0;pwned\x07 over\rwritten \xc2\x9b" "31m \xe2\x80\xae" "reversed" : "")

static fmi2Status warn(Probe *p) {
    int every = p->i[VR_WARN_EVERY];
    if (every <= 0 || p->steps % every != 0) return fmi2OK;
    size_t size = p->i[VR_WARN_BYTES] > 0 ? (size_t)p->i[VR_WARN_BYTES] : 1;
    char head[256];
    snprintf(head, sizeof head, "probe warning%s%s", ESCAPES(p), p->i[VR_WARN_DISTINCT] ? " at step " : "");
    char *text = malloc(size + 64);
    if (!text) return fmi2Warning;
    if (p->i[VR_WARN_DISTINCT]) snprintf(text, size + 64, "%s%ld", head, p->steps);
    else snprintf(text, size + 64, "%s", head);
    size_t n = strlen(text);
    if (n < size) { memset(text + n, '.', size - n); text[size] = '\0'; }
    if (p->cb.logger) p->cb.logger(p->cb.componentEnvironment, p->name, fmi2Warning, "logStatusWarning", "%s", text);
    free(text);
    return fmi2Warning;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)c; (void)on; (void)n; (void)cats; return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)guid; (void)resources; (void)visible; (void)loggingOn;
    if (type != fmi2CoSimulation || !functions) return NULL;
    Probe *p = calloc(1, sizeof *p);
    if (!p) return NULL;
    snprintf(p->name, sizeof p->name, "%s", name ? name : "probe");
    p->cb = *functions;
    p->r[VR_BAD_FROM] = 0.0;
    p->i[VR_BAD_OUTPUTS] = 63;
    p->i[VR_WARN_BYTES] = 40;
    outputs(p);
    return p;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real start, fmi2Boolean sd, fmi2Real stop) {
    (void)td; (void)tol; (void)sd; (void)stop; ((Probe *)c)->time = start; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { outputs((Probe *)c); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { ((Probe *)c)->time = 0; ((Probe *)c)->steps = 0; return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NVR) return fmi2Error; v[k] = ((Probe *)c)->r[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NVR) return fmi2Error; ((Probe *)c)->r[vr[k]] = v[k]; }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NVR) return fmi2Error; v[k] = ((Probe *)c)->i[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NVR) return fmi2Error; ((Probe *)c)->i[vr[k]] = v[k]; }
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    (void)noSetPrior;
    Probe *p = c;
    p->steps++;
    p->time = t + h;
    outputs(p);
    if (p->i[VR_FAIL_STEP] > 0 && p->steps == p->i[VR_FAIL_STEP]) {
        if (p->cb.logger) p->cb.logger(p->cb.componentEnvironment, p->name, fmi2Error, "logStatusError",
                                       "probe failure%s at step %ld", ESCAPES(p), p->steps);
        return fmi2Error;
    }
    return warn(p);
}

#define UNSUPPORTED { (void)c; return fmi2Error; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; UNSUPPORTED }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)s; UNSUPPORTED }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)s; UNSUPPORTED }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { (void)s; (void)n; UNSUPPORTED }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { (void)s; (void)b; (void)n; UNSUPPORTED }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { (void)s; (void)b; (void)n; UNSUPPORTED }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[],
                                        size_t nz, const fmi2Real du[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz; UNSUPPORTED
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v; UNSUPPORTED
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) {
    (void)vr; (void)n; (void)o; (void)v; UNSUPPORTED
}
fmi2Status fmi2CancelStep(fmi2Component c) UNSUPPORTED
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { (void)s; (void)v; UNSUPPORTED }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) { (void)s; (void)v; UNSUPPORTED }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { (void)s; (void)v; UNSUPPORTED }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) { (void)s; (void)v; UNSUPPORTED }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { (void)s; (void)v; UNSUPPORTED }
