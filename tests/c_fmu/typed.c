/* A small FMI 2.0 co-simulation FMU in C, for the master's tests: one variable of each type in,
 * one of each type out, and a terminate request.
 *
 *   Real     vr 0 u (input), 1 y = gain * u (output), 2 gain (parameter, default 3)
 *   Integer  vr 0 count (output: steps taken), 1 limit (parameter: ask to end after this many
 *            steps, 0 never), 2 n_in (input), 3 n_twice = 2 n_in (output)
 *   Boolean  vr 0 odd = count is odd (output), 1 b_in (input), 2 b_not = !b_in (output)
 *   String   vr 0 label = "c<count>" (output), 1 s_in (input), 2 s_echo = s_in + "!" (output)
 *
 * When count reaches limit, fmi2DoStep from t returns fmi2Discard with fmi2Terminated true and
 * fmi2LastSuccessfulTime t + h / 2: the FMU got half way through the step before it ended.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    double u, gain, time, last_time;
    int count, limit, n_in, b_in, terminated;
    char s_in[64], label[32], s_echo[72];
    const fmi2CallbackFunctions *cb;
    fmi2String name;
} Model;

static void reset(Model *m) {
    m->u = 0.0;
    m->gain = 3.0;
    m->time = m->last_time = 0.0;
    m->count = m->limit = m->n_in = m->b_in = m->terminated = 0;
    m->s_in[0] = '\0';
}

static void refresh(Model *m) {
    snprintf(m->label, sizeof m->label, "c%d", m->count);
    snprintf(m->s_echo, sizeof m->s_echo, "%s!", m->s_in);
}

static fmi2Status bad_vr(Model *m, const char *type, fmi2ValueReference vr) {
    m->cb->logger(m->cb->componentEnvironment, m->name, fmi2Error, "logStatusError",
                  "no %s variable with value reference %u", type, (unsigned)vr);
    return fmi2Error;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String x[]) {
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String location, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    Model *m = calloc(1, sizeof(Model));
    if (m == NULL || type != fmi2CoSimulation) {
        free(m);
        return NULL;
    }
    m->cb = cb;
    m->name = name;
    reset(m);
    refresh(m);
    return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    ((Model *)c)->time = start;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) {
    reset((Model *)c);
    refresh((Model *)c);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
        case 0: v[i] = m->u; break;
        case 1: v[i] = m->gain * m->u; break;
        case 2: v[i] = m->gain; break;
        default: return bad_vr(m, "Real", vr[i]);
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
        case 0: v[i] = m->count; break;
        case 1: v[i] = m->limit; break;
        case 2: v[i] = m->n_in; break;
        case 3: v[i] = 2 * m->n_in; break;
        default: return bad_vr(m, "Integer", vr[i]);
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
        case 0: v[i] = m->count % 2 == 1; break;
        case 1: v[i] = m->b_in; break;
        case 2: v[i] = !m->b_in; break;
        default: return bad_vr(m, "Boolean", vr[i]);
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String v[]) {
    Model *m = c;
    refresh(m);
    for (size_t i = 0; i < n; i++) {
        switch (vr[i]) {
        case 0: v[i] = m->label; break;
        case 1: v[i] = m->s_in; break;
        case 2: v[i] = m->s_echo; break;
        default: return bad_vr(m, "String", vr[i]);
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 0) m->u = v[i];
        else if (vr[i] == 2) m->gain = v[i];
        else return bad_vr(m, "settable Real", vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 1) m->limit = v[i];
        else if (vr[i] == 2) m->n_in = v[i];
        else return bad_vr(m, "settable Integer", vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 1) m->b_in = v[i] != fmi2False;
        else return bad_vr(m, "settable Boolean", vr[i]);
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) {
    Model *m = c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 1) return bad_vr(m, "settable String", vr[i]);
        snprintf(m->s_in, sizeof m->s_in, "%s", v[i] ? v[i] : "");
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    Model *m = c;
    if (m->limit > 0 && m->count >= m->limit) {
        m->terminated = 1;
        m->last_time = t + 0.5 * h;
        return fmi2Discard;
    }
    m->count += 1;
    m->time = m->last_time = t + h;
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Model *)c)->last_time;
    return fmi2OK;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    if (s != fmi2Terminated) return fmi2Discard;
    *v = ((Model *)c)->terminated;
    return fmi2OK;
}

/* What this FMU does not do (its modelDescription says so): refused. */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) {
    return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
    return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *s) {
    return fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[]) {
    return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[]) {
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[], fmi2Real v[]) {
    return fmi2Error;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    return fmi2Discard;
}
