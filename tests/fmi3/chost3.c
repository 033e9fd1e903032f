/*
 * Minimal native FMI 3.0 host used as a test harness (no Python in it), built at test time
 * against FMPy's FMI 3.0 headers (fmi3FunctionTypes.h).
 *
 * Usage: chost3 <unpacked-fmu-dir> <modelIdentifier> <instantiationToken> <vr input>
 *               <vr output> <vr parameter> <bad parameter value>
 *
 * It dlopens <dir>/binaries/x86_64-linux/<modelIdentifier>.so (RTLD_LOCAL), runs the misuse
 * cases of the FMI 3.0 status tests against a model-exchange and then co-simulation
 * instances (unknown value references, wrong nValues, NULL arrays and instances, set on an
 * output, calls out of order, an invalid parameter, functions pythonfmu3 does not implement,
 * freed and foreign FMU states, garbage to deserialize, rejected steps, free after an error
 * and new instances after it; the last one steps with input = 0.01; then 100 rejected
 * initializations without a logger, each freed) and prints "<case> <status>" per case; the
 * FMU's log goes to stderr as "[fmu status=<s> <category>] <message>". After each fmi3Error
 * for a live instance a probe checks that the instance is in FMI's error state
 * ("<case>_in_error_state"), then fmi3Reset ("<case>_reset") or fmi3SetFMUState of a state
 * taken before the error ("<case>_restored") leaves it.
 *
 * Exit codes: 0 done, 2 usage, 3 dlopen/dlsym failure, 4 an instantiation failed.
 */
#include <dlfcn.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3FunctionTypes.h"

static void host_logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                        fmi3String message)
{
    (void)env;
    fprintf(stderr, "[fmu status=%d %s] %s\n", (int)status, category ? category : "",
            message ? message : "");
}

static void *lib;

static void *sym(const char *name)
{
    void *p = dlsym(lib, name);
    if (p == NULL) {
        fprintf(stderr, "chost3: missing symbol %s: %s\n", name, dlerror());
        exit(3);
    }
    return p;
}

#define FN(name) fmi3##name##TYPE *name = (fmi3##name##TYPE *)sym("fmi3" #name)
#define CASE(name, call) printf("%s %d\n", name, (int)(call)); fflush(stdout)

int main(int argc, char **argv)
{
    char lib_path[PATH_MAX], resources[PATH_MAX];
    if (argc < 8) {
        fprintf(stderr, "usage: chost3 <fmu-dir> <id> <token> <vr-in> <vr-out> <vr-par> <bad>\n");
        return 2;
    }
    const char *dir = argv[1], *ident = argv[2], *token = argv[3];
    fmi3ValueReference vin = (fmi3ValueReference)strtoul(argv[4], NULL, 10);
    fmi3ValueReference vout = (fmi3ValueReference)strtoul(argv[5], NULL, 10);
    fmi3ValueReference vpar = (fmi3ValueReference)strtoul(argv[6], NULL, 10);
    fmi3Float64 bad = strtod(argv[7], NULL);
    snprintf(lib_path, sizeof lib_path, "%s/binaries/x86_64-linux/%s.so", dir, ident);
    snprintf(resources, sizeof resources, "%s/resources/", dir);
    lib = dlopen(lib_path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "chost3: dlopen failed: %s\n", dlerror());
        return 3;
    }
    FN(InstantiateModelExchange);
    FN(InstantiateCoSimulation);
    FN(InstantiateScheduledExecution);
    FN(FreeInstance);
    FN(EnterInitializationMode);
    FN(ExitInitializationMode);
    FN(EnterContinuousTimeMode);
    FN(UpdateDiscreteStates);
    FN(SetTime);
    FN(GetContinuousStateDerivatives);
    FN(GetFloat64);
    FN(SetFloat64);
    FN(GetInt32);
    FN(GetFloat32);
    FN(GetFMUState);
    FN(SetFMUState);
    FN(FreeFMUState);
    FN(SerializedFMUStateSize);
    FN(SerializeFMUState);
    FN(DeserializeFMUState);
    FN(DoStep);
    FN(Reset);
    FN(Terminate);

    fmi3Float64 v = 0.0, two[2], one = 1.0, dx[4];
    fmi3Int32 iv = 0;
    fmi3Float32 fv = 0.0f;
    fmi3ValueReference unknown = 99999;
    fmi3Boolean b1, b2, b3, b4, b5;
    fmi3Float64 next, last;

    /* ---- model exchange; logging off: errors must reach the logger all the same ---- */
    fmi3Instance c = InstantiateModelExchange("me", token, resources, fmi3False, fmi3False,
                                              NULL, host_logger);
    if (c == NULL) {
        fprintf(stderr, "chost3: fmi3InstantiateModelExchange returned NULL\n");
        return 4;
    }
    CASE("instantiate_wrong_token",
         InstantiateModelExchange("x", "{wrong}", resources, 0, 0, NULL, host_logger) == NULL ? 3 : 0);
    CASE("instantiate_scheduled_execution",
         InstantiateScheduledExecution("x", token, resources, 0, 0, NULL, host_logger, NULL, NULL,
                                       NULL) == NULL ? 3 : 0);
    /* every fmi3Error puts the instance into FMI's error state: each such case is followed
       by a probe that the mode before the error allows and the error state refuses
       ("... called in state error"), then the instance leaves the error state by fmi3Reset
       or by fmi3SetFMUState of a state taken before the error */
    fmi3FMUState in_instantiated = NULL;
    CASE("get_state_instantiated", GetFMUState(c, &in_instantiated));
#define PROBE_INSTANTIATED(name) CASE(name "_in_error_state", SetFloat64(c, &vin, 1, &one, 1))
    CASE("get_float64_unknown_vr", GetFloat64(c, &unknown, 1, &v, 1));
    PROBE_INSTANTIATED("get_float64_unknown_vr");
    CASE("get_float64_unknown_vr_reset", Reset(c));
    CASE("get_int32_of_float64", GetInt32(c, &vout, 1, &iv, 1));
    PROBE_INSTANTIATED("get_int32_of_float64");
    CASE("get_int32_of_float64_restored", SetFMUState(c, in_instantiated));
    CASE("get_float64_wrong_nvalues", GetFloat64(c, &vout, 1, two, 2));
    PROBE_INSTANTIATED("get_float64_wrong_nvalues");
    CASE("get_float64_wrong_nvalues_reset", Reset(c));
    CASE("get_float64_null_values", GetFloat64(c, &vout, 1, NULL, 1));
    PROBE_INSTANTIATED("get_float64_null_values");
    CASE("get_float64_null_values_restored", SetFMUState(c, in_instantiated));
    CASE("get_float64_null_vrs", GetFloat64(c, NULL, 2, two, 2));
    PROBE_INSTANTIATED("get_float64_null_vrs");
    CASE("get_float64_null_vrs_reset", Reset(c));
    /* no instance to put into the error state: c stays usable */
    CASE("get_float64_null_instance", GetFloat64(NULL, &vout, 1, &v, 1));
    CASE("get_float64_foreign_instance", GetFloat64((fmi3Instance)&v, &vout, 1, &v, 1));
    CASE("set_input_after_foreign_instance", SetFloat64(c, &vin, 1, &one, 1));
    CASE("get_float32_not_implemented", GetFloat32(c, &vout, 1, &fv, 1));
    PROBE_INSTANTIATED("get_float32_not_implemented");
    CASE("get_float32_not_implemented_restored", SetFMUState(c, in_instantiated));
    CASE("set_float64_output", SetFloat64(c, &vout, 1, &one, 1));
    PROBE_INSTANTIATED("set_float64_output");
    CASE("set_float64_output_reset", Reset(c));
    CASE("do_step_on_model_exchange", DoStep(c, 0.0, 1e-3, 0, &b1, &b2, &b3, &last));
    PROBE_INSTANTIATED("do_step_on_model_exchange");
    CASE("do_step_on_model_exchange_restored", SetFMUState(c, in_instantiated));
    CASE("enter_continuous_before_init", EnterContinuousTimeMode(c));
    PROBE_INSTANTIATED("enter_continuous_before_init");
    CASE("enter_continuous_before_init_reset", Reset(c));
    CASE("free_instantiated_state", FreeFMUState(c, &in_instantiated));
    CASE("set_bad_parameter", SetFloat64(c, &vpar, 1, &bad, 1));
    CASE("enter_init", EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0));
    CASE("exit_init_bad_parameter", ExitInitializationMode(c));
    CASE("update_discrete_after_error", UpdateDiscreteStates(c, &b1, &b2, &b3, &b4, &b5, &next));
    CASE("get_float64_after_error", GetFloat64(c, &vout, 1, &v, 1));
    CASE("reset_after_error", Reset(c));
    CASE("enter_init_after_reset", EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0));
    CASE("set_input", SetFloat64(c, &vin, 1, &one, 1));
    CASE("exit_init_after_reset", ExitInitializationMode(c));
    CASE("update_discrete_states", UpdateDiscreteStates(c, &b1, &b2, &b3, &b4, &b5, &next));
    CASE("enter_continuous", EnterContinuousTimeMode(c));
    CASE("set_time", SetTime(c, 1e-3));
    fmi3FMUState good = NULL;
    CASE("get_good_state", GetFMUState(c, &good)); /* in ContinuousTimeMode */
#define PROBE_CONTINUOUS(name)                                      \
    CASE(name "_in_error_state", SetTime(c, 1e-3));                 \
    CASE(name "_restored", SetFMUState(c, good))
    CASE("get_derivatives_wrong_n", GetContinuousStateDerivatives(c, dx, 3));
    PROBE_CONTINUOUS("get_derivatives_wrong_n");
    CASE("get_derivatives", GetContinuousStateDerivatives(c, dx, 4));
    CASE("set_fixed_parameter_after_init", SetFloat64(c, &vpar, 1, &one, 1));
    PROBE_CONTINUOUS("set_fixed_parameter_after_init");
    fmi3FMUState s = NULL, stale, d = NULL;
    CASE("get_state", GetFMUState(c, &s));
    {
        size_t n = 0;
        fmi3Byte *bytes;
        CASE("serialized_size", SerializedFMUStateSize(c, s, &n));
        bytes = malloc(n);
        CASE("serialize_too_small", SerializeFMUState(c, s, bytes, n - 1));
        PROBE_CONTINUOUS("serialize_too_small");
        CASE("serialize", SerializeFMUState(c, s, bytes, n));
        CASE("deserialize", DeserializeFMUState(c, bytes, n, &d));
        CASE("set_deserialized_state", SetFMUState(c, d));
        free(bytes);
    }
    stale = s;
    CASE("free_state", FreeFMUState(c, &s));
    CASE("set_freed_state", SetFMUState(c, stale));
    PROBE_CONTINUOUS("set_freed_state");
    CASE("free_freed_state", FreeFMUState(c, &stale));
    PROBE_CONTINUOUS("free_freed_state");
    CASE("set_foreign_state", SetFMUState(c, (fmi3FMUState)&v));
    PROBE_CONTINUOUS("set_foreign_state");
    CASE("set_null_state", SetFMUState(c, NULL));
    PROBE_CONTINUOUS("set_null_state");
    {
        static const fmi3Byte garbage[] = "certainly not an FMU state";
        fmi3FMUState g = NULL;
        CASE("deserialize_garbage", DeserializeFMUState(c, garbage, sizeof garbage, &g));
    }
    PROBE_CONTINUOUS("deserialize_garbage");
    CASE("get_derivatives_still_works", GetContinuousStateDerivatives(c, dx, 4));
    CASE("free_good_state", FreeFMUState(c, &good));
    CASE("terminate", Terminate(c));
    CASE("set_time_after_terminate", SetTime(c, 2e-3));
    FreeInstance(c);
    FreeInstance(c); /* a freed instance: ignored */
    FreeInstance(NULL);

    /* ---- co-simulation ---- */
    c = InstantiateCoSimulation("cs", token, resources, 0, 0, 0, 0, NULL, 0, NULL, host_logger,
                                NULL);
    CASE("cs_instantiate", c == NULL ? 3 : 0);
    if (c == NULL) return 4;
    CASE("cs_event_mode_used", InstantiateCoSimulation("x", token, resources, 0, 0, 1, 0, NULL, 0,
                                                       NULL, host_logger, NULL) == NULL ? 3 : 0);
    CASE("cs_set_state_of_freed_instance", SetFMUState(c, d)); /* d went with its instance */
    PROBE_INSTANTIATED("cs_set_state_of_freed_instance");
    CASE("cs_set_state_of_freed_instance_reset", Reset(c));
    CASE("cs_enter_init", EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0));
    CASE("cs_exit_init", ExitInitializationMode(c));
    fmi3FMUState at0 = NULL, at1 = NULL;
    CASE("cs_get_state_at_0", GetFMUState(c, &at0)); /* in StepMode at t = 0 */
    CASE("cs_set_time", SetTime(c, 0.0));
    CASE("cs_set_time_in_error_state", DoStep(c, 0.0, 1e-3, 0, &b1, &b2, &b3, &last));
    CASE("cs_set_time_restored", SetFMUState(c, at0));
    CASE("cs_do_step", DoStep(c, 0.0, 1e-3, 0, &b1, &b2, &b3, &last));
    CASE("cs_do_step_wrong_time", DoStep(c, 0.5, 1e-3, 0, &b1, &b2, &b3, &last));
    CASE("cs_do_step_negative_h", DoStep(c, 1e-3, -1e-3, 0, &b1, &b2, &b3, &last));
    CASE("cs_get_state_at_1ms", GetFMUState(c, &at1)); /* the discards left it in StepMode */
    CASE("cs_do_step_null_pointer", DoStep(c, 1e-3, 1e-3, 0, &b1, NULL, &b3, &last));
    CASE("cs_do_step_null_pointer_in_error_state", DoStep(c, 1e-3, 1e-3, 0, &b1, &b2, &b3, &last));
    CASE("cs_do_step_null_pointer_restored", SetFMUState(c, at1));
    CASE("cs_do_step_after_discard", DoStep(c, 1e-3, 1e-3, 0, &b1, &b2, &b3, &last));
    printf("cs_last_successful_time %.17g\n", last);
    FreeInstance(c);
    c = InstantiateCoSimulation("cs2", token, resources, 0, 0, 0, 0, NULL, 0, NULL, host_logger,
                                NULL);
    EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0);
    SetFloat64(c, &vpar, 1, &bad, 1);
    CASE("cs2_exit_init_bad_parameter", ExitInitializationMode(c));
    FreeInstance(c);
    c = InstantiateCoSimulation("cs3", token, resources, 0, 0, 0, 0, NULL, 0, NULL, host_logger,
                                NULL);
    EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0);
    {
        fmi3Float64 u = 0.01;
        SetFloat64(c, &vin, 1, &u, 1);
    }
    CASE("cs3_exit_init", ExitInitializationMode(c));
    CASE("cs3_do_step", DoStep(c, 0.0, 1e-3, 0, &b1, &b2, &b3, &last));
    CASE("cs3_get_float64", GetFloat64(c, &vout, 1, &v, 1));
    printf("cs3_output %.17g\n", v);
    FreeInstance(c);
    /* rejected initializations over and over, each instance freed after its error */
    {
        int errors = 0;
        for (int i = 0; i < 100; ++i) {
            c = InstantiateCoSimulation("again", token, resources, 0, 0, 0, 0, NULL, 0, NULL,
                                        NULL, NULL); /* no logger: allowed in FMI 3.0 */
            if (c == NULL) break;
            SetFloat64(c, &vpar, 1, &bad, 1);
            EnterInitializationMode(c, 0, 0.0, 0.0, 0, 0.0);
            errors += ExitInitializationMode(c) == fmi3Error;
            FreeInstance(c);
        }
        printf("repeat_bad_parameter_errors %d\n", errors);
    }
    dlclose(lib);
    return 0;
}
