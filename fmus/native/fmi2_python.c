/* fmi2_python.c: morphsim's FMI 2.0 co-simulation export layer for models written in Python.
 *
 * Every morphsim FMU ships this file, compiled by build_fmus.py, as its only binary
 * (binaries/linux64/<model>.so). The model itself is a Python class, a subclass of
 * pythonfmu.Fmi2Slave, in the FMU's resources folder; this layer is the FMI side of that class.
 * It was written here for morphsim (docs/fmus.md); it calls the Python class through the
 * protocol of pythonfmu 0.7's Fmi2Slave (its method names and arguments), and through two
 * optional methods of morphsim's slaves, real_reader(vrs) and real_writer(vrs): the plan that
 * each fmi2GetReal / fmi2SetReal of that array of value references then calls directly.
 *
 * fmi2Instantiate
 *   starts the embedded interpreter if the process has none (a native host); inside a Python
 *   host (fmpy, libcosimpy) the host's interpreter is used as it is. It puts the resources
 *   folder (from fmuResourceLocation, a file:// URI) first on sys.path, imports the module
 *   named in resources/slavemodule.txt (afresh if a module of that name was imported from
 *   another folder), takes the module's subclass of Fmi2Slave and constructs it with
 *   instance_name, resources and visible, then fetches its log queue (_get_log_queue()).
 * every other call
 *   takes the GIL (PyGILState_Ensure/Release), calls the slave's method (setup_experiment,
 *   do_step, get_real, ...), then passes what the slave logged (LogMsg: status, category, msg)
 *   to the host's logger. A Python exception is logged at fmi2Error with the FMI function's
 *   name and the traceback, and the call returns fmi2Error; the instance keeps its Python
 *   objects (nothing is released twice) and stays usable.
 * teardown
 *   fmi2FreeInstance releases the instance's Python objects under the GIL. The interpreter is
 *   finalized at most once, only if this library started it, from an exit handler, and only
 *   when no instance or FMU state of any morphsim FMU in the process is alive. There is no
 *   library destructor and no object with a static destructor, and the library is linked
 *   -z nodelete, so dlclose never unloads code that Python may still reference.
 *
 * The FMI types and function declarations are the standard's headers, as fmpy ships them
 * (build_fmus.py adds fmpy's c-code folder to the include path). C11; gcc -Wall -Wextra.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

/* ------------------------------------------------------------------------------------------ */
/* The interpreter: who started it, and the exit handler that finalizes it                    */
/* ------------------------------------------------------------------------------------------ */

/* Serializes starting the interpreter and registering the exit handler (a host may
 * instantiate from several threads at once). A mutex needs no destructor. */
static pthread_mutex_t start_lock = PTHREAD_MUTEX_INITIALIZER;
static int started_here;          /* this library started the interpreter */
static int start_failed;          /* it tried and failed: never try again in this process */
static int finalizer_registered;  /* finalize_python is registered with atexit */
static pthread_t start_thread;    /* the thread that started it: Python's main thread */
static PyThreadState *main_state; /* that thread's state, saved while the GIL is released */

/* Instances and FMU states of this copy of the library not yet freed. A process may load
 * several copies (every FMU has its own binary file), so the exit handler also reads the
 * count of all copies, which lives in the interpreter (ALIVE_KEY). */
static atomic_int held;

/* sys.<ALIVE_KEY>: the Python objects (instances and FMU states) that every copy of this
 * layer in the process holds. Kept in the interpreter because it is the one thing all the
 * copies share; read and written under the GIL. */
#define ALIVE_KEY "_morphsim_fmi2_alive"

static long alive_in_process(void) {
    PyObject *now = PySys_GetObject(ALIVE_KEY); /* borrowed; NULL without an exception */
    if (now == NULL || !PyLong_Check(now)) return 0;
    long n = PyLong_AsLong(now);
    if (n == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    return n;
}

/* Adds delta to sys.<ALIVE_KEY> and to this copy's count. GIL held. */
static void count_alive(int delta) {
    PyObject *n = PyLong_FromLong(alive_in_process() + delta);
    if (n == NULL || PySys_SetObject(ALIVE_KEY, n) != 0) PyErr_Clear();
    Py_XDECREF(n);
    atomic_fetch_add(&held, delta);
}

/* Registered with atexit by the first fmi2Instantiate after this library started the
 * interpreter, i.e. once the slave module has imported numpy and its libraries: exit handlers
 * run last in, first out, and library destructors (libgfortran's close_units) after all of
 * them, so Python is finalized while every library it uses is still intact.
 *
 * It leaves the interpreter running (the process is ending anyway) when
 *  - an instance or FMU state is still alive: a host may free it later, from an exit handler
 *    registered before this one (a C++ host's static destructors), and that needs Python;
 *  - exit() was called on another thread than the one that started Python: the saved main
 *    thread state belongs to that thread, and Py_FinalizeEx must run on it;
 *  - exit() was called while this thread holds the GIL (from inside a Python call, e.g. a
 *    host's logger callback): restoring the main thread state would deadlock. */
static void finalize_python(void) {
    if (!started_here || main_state == NULL || !Py_IsInitialized()) return;
    if (atomic_load(&held) > 0) return;
    if (!pthread_equal(pthread_self(), start_thread)) return;
    if (PyGILState_Check()) return;
    PyEval_RestoreThread(main_state);
    if (alive_in_process() > 0) { /* another copy's instance is alive */
        main_state = PyEval_SaveThread();
        return;
    }
    main_state = NULL;
    Py_FinalizeEx();
}

/* ------------------------------------------------------------------------------------------ */
/* Instances                                                                                  */
/* ------------------------------------------------------------------------------------------ */

/* The slave's methods this layer calls, in the order of METHOD_NAMES. */
enum {
    M_SETUP_EXPERIMENT,
    M_ENTER_INITIALIZATION_MODE,
    M_EXIT_INITIALIZATION_MODE,
    M_DO_STEP,
    M_TERMINATE,
    M_GET_REAL,
    M_GET_INTEGER,
    M_GET_BOOLEAN,
    M_GET_STRING,
    M_SET_REAL,
    M_SET_INTEGER,
    M_SET_BOOLEAN,
    M_SET_STRING,
    M_GET_FMU_STATE,
    M_SET_FMU_STATE,
    M_STATE_TO_BYTES,
    M_STATE_FROM_BYTES,
    M_GET_LOG_QUEUE,
    M_REAL_READER, /* optional: morphsim's slaves make a plan per array of Reals */
    M_REAL_WRITER,
    A_STATUS, /* the attributes of a logged message (pythonfmu's LogMsg) */
    A_CATEGORY,
    A_MSG,
    N_NAMES
};

static const char *const METHOD_NAMES[N_NAMES] = {
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode",
    "do_step",          "terminate",                 "get_real",
    "get_integer",      "get_boolean",               "get_string",
    "set_real",         "set_integer",               "set_boolean",
    "set_string",       "_get_fmu_state",            "_set_fmu_state",
    "_fmu_state_to_bytes", "_fmu_state_from_bytes",  "_get_log_queue",
    "real_reader",      "real_writer",
    "status",           "category",                  "msg",
};

#define INSTANCE_MAGIC 0x6d664932u /* "mfI2": a component this layer made */
#define STATE_MAGIC 0x6d665332u    /* "mfS2": an FMU state this layer made */

/* A slave's plan for one array of Real value references: the callable its real_reader(vrs)
 * (a get: no arguments, returns the values) or real_writer(vrs) (a set: takes the values) made
 * once, called at every fmi2GetReal or fmi2SetReal of the same array instead of
 * get_real(vrs) or set_real(vrs, values): no list of references, no lookup per call. */
#define N_PLANS 16 /* per kind and instance; beyond them, the plain path */
enum { READER, WRITER };
typedef struct {
    size_t nvr;
    fmi2ValueReference *vr; /* a copy */
    PyObject *plan;
} Plan;

typedef struct {
    unsigned magic;
    char *name;      /* instanceName, copied */
    char *resources; /* the resources folder, a path */
    fmi2CallbackFunctions callbacks;
    int logging_on;
    char **categories; /* fmi2SetDebugLogging's categories; none = all */
    size_t n_categories;
    int counted; /* counted in held / sys.<ALIVE_KEY> */
    PyObject *names[N_NAMES]; /* interned method and attribute names */
    PyObject *cls;            /* the slave class */
    PyObject *kwargs;         /* its constructor's keyword arguments (again for fmi2Reset) */
    PyObject *slave;          /* the instance */
    PyObject *log_queue;      /* the instance's list of LogMsg */
    char *strings;            /* what the last fmi2GetString returned points into */
    fmi2Real last_successful_time;
    int terminated; /* a doStep returned False: fmi2GetBooleanStatus(fmi2Terminated) */
    Plan plans[2][N_PLANS]; /* [READER], [WRITER]: the slave's, while it lives */
    int n_plans[2];
    int no_plans; /* the slave has no real_reader / real_writer (not one of morphsim's) */
} Instance;

typedef struct {
    unsigned magic;
    PyObject *state; /* what _get_fmu_state or _fmu_state_from_bytes returned */
    PyObject *bytes; /* its serialization, between fmi2SerializedFMUstateSize and Serialize */
} State;

static char *copy_string(const char *s) {
    if (s == NULL) s = "";
    size_t n = strlen(s) + 1;
    char *c = malloc(n);
    if (c != NULL) memcpy(c, s, n);
    return c;
}

/* ------------------------------------------------------------------------------------------ */
/* Logging                                                                                    */
/* ------------------------------------------------------------------------------------------ */

static const char *category_of(fmi2Status status) {
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* Errors always reach the host (so that a failure is explained even with debug logging
 * off); other messages when debug logging is on and their category is enabled (no category
 * given = all; "logAll" enables every category). */
static int wanted(const Instance *in, fmi2Status status, const char *category) {
    if (status >= fmi2Error) return 1;
    if (!in->logging_on) return 0;
    if (in->n_categories == 0) return 1;
    for (size_t i = 0; i < in->n_categories; i++) {
        if (strcmp(in->categories[i], "logAll") == 0 || strcmp(in->categories[i], category) == 0)
            return 1;
    }
    return 0;
}

/* Passes text to the host's logger. The logger's message is a printf format (hosts built on
 * the FMI Library format it with the call's further arguments, of which there are none), so
 * every '%' is doubled: a message like "throttle 100 %" cannot be read as a conversion. */
static void emit(const Instance *in, fmi2Status status, const char *category, const char *text) {
    if (in->callbacks.logger == NULL) return;
    if (category == NULL || *category == '\0') category = category_of(status);
    if (!wanted(in, status, category)) return;
    size_t n = strlen(text), percents = 0;
    for (const char *p = text; *p; p++) percents += *p == '%';
    if (percents == 0) {
        in->callbacks.logger(in->callbacks.componentEnvironment, in->name, status, category,
                             text);
        return;
    }
    char *escaped = malloc(n + percents + 1);
    if (escaped == NULL) return;
    char *q = escaped;
    for (const char *p = text; *p; p++) {
        *q++ = *p;
        if (*p == '%') *q++ = '%';
    }
    *q = '\0';
    in->callbacks.logger(in->callbacks.componentEnvironment, in->name, status, category,
                         escaped);
    free(escaped);
}

__attribute__((format(printf, 3, 4))) static void emitf(const Instance *in, fmi2Status status,
                                                        const char *format, ...) {
    va_list args;
    va_start(args, format);
    char fixed[512];
    int n = vsnprintf(fixed, sizeof fixed, format, args);
    va_end(args);
    if (n < 0) return;
    if ((size_t)n < sizeof fixed) {
        emit(in, status, NULL, fixed);
        return;
    }
    char *text = malloc((size_t)n + 1);
    if (text == NULL) {
        emit(in, status, NULL, fixed); /* truncated rather than nothing */
        return;
    }
    va_start(args, format);
    vsnprintf(text, (size_t)n + 1, format, args);
    va_end(args);
    emit(in, status, NULL, text);
    free(text);
}

/* Passes the messages the slave has queued to the host's logger and empties the queue. The
 * queue is emptied first, so a logger that calls back into this instance does not see the
 * same messages again. GIL held; no exception pending on entry, none left on return. */
static void drain_log(Instance *in) {
    PyObject *queue = in->log_queue;
    if (queue == NULL || !PyList_Check(queue) || PyList_GET_SIZE(queue) == 0) return;
    Py_ssize_t n = PyList_GET_SIZE(queue);
    PyObject *messages = PyList_GetSlice(queue, 0, n);
    if (messages == NULL || PyList_SetSlice(queue, 0, n, NULL) != 0) {
        PyErr_Clear();
        Py_XDECREF(messages);
        emit(in, fmi2Warning, NULL, "the slave's log queue could not be read");
        return;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *message = PyList_GET_ITEM(messages, i); /* borrowed */
        PyObject *status = PyObject_GetAttr(message, in->names[A_STATUS]);
        PyObject *category = PyObject_GetAttr(message, in->names[A_CATEGORY]);
        PyObject *msg = PyObject_GetAttr(message, in->names[A_MSG]);
        PyObject *text = msg != NULL ? PyObject_Str(msg) : NULL;
        long s = status != NULL ? PyLong_AsLong(status) : -1;
        const char *utf8 = text != NULL ? PyUnicode_AsUTF8(text) : NULL;
        const char *cat = NULL;
        if (category != NULL && PyUnicode_Check(category)) cat = PyUnicode_AsUTF8(category);
        if (utf8 == NULL || s < fmi2OK || s > fmi2Fatal) {
            PyErr_Clear();
            emit(in, fmi2Warning, NULL, "the slave logged a message that is not a LogMsg");
        } else {
            emit(in, (fmi2Status)s, cat, utf8);
        }
        PyErr_Clear();
        Py_XDECREF(status);
        Py_XDECREF(category);
        Py_XDECREF(msg);
        Py_XDECREF(text);
    }
    Py_DECREF(messages);
}

/* The pending Python exception as text (its traceback, "Type: message" last), cleared;
 * malloc'd, or NULL if even that failed. GIL held. */
static char *take_exception(void) {
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    if (type == NULL) return copy_string("(no Python exception was set)");
    PyErr_NormalizeException(&type, &value, &tb);
    if (value != NULL && tb != NULL) PyException_SetTraceback(value, tb);
    char *text = NULL;
    PyObject *module = PyImport_ImportModule("traceback");
    PyObject *lines = module == NULL ? NULL
                                     : PyObject_CallMethod(module, "format_exception", "OOO", type,
                                                           value ? value : Py_None,
                                                           tb ? tb : Py_None);
    PyObject *empty = PyUnicode_FromString("");
    PyObject *joined = lines != NULL && empty != NULL ? PyUnicode_Join(empty, lines) : NULL;
    const char *utf8 = joined != NULL ? PyUnicode_AsUTF8(joined) : NULL;
    if (utf8 == NULL) { /* traceback failed (out of memory?): the exception's str alone */
        PyErr_Clear();
        PyObject *str = value != NULL ? PyObject_Str(value) : NULL;
        utf8 = str != NULL ? PyUnicode_AsUTF8(str) : NULL;
        text = copy_string(utf8 != NULL ? utf8 : "(an exception that cannot be formatted)");
        Py_XDECREF(str);
    } else {
        text = copy_string(utf8);
    }
    PyErr_Clear();
    Py_XDECREF(joined);
    Py_XDECREF(empty);
    Py_XDECREF(lines);
    Py_XDECREF(module);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
    if (text != NULL) { /* the traceback ends with a newline; the log line does not */
        size_t n = strlen(text);
        while (n > 0 && text[n - 1] == '\n') text[--n] = '\0';
    }
    return text;
}

/* Reports the pending Python exception of an FMI call: first what the slave logged before it
 * raised, then the exception at fmi2Error. The instance's Python objects are left as they are
 * (they are released once, by fmi2FreeInstance). GIL held. */
static fmi2Status python_failed(Instance *in, const char *function) {
    char *why = take_exception();
    drain_log(in);
    emitf(in, fmi2Error, "%s: the Python slave raised an exception:\n%s", function,
          why != NULL ? why : "(out of memory)");
    free(why);
    return fmi2Error;
}

/* ------------------------------------------------------------------------------------------ */
/* Calls                                                                                      */
/* ------------------------------------------------------------------------------------------ */

/* The component as this layer's instance, or NULL if it is not one (nothing to log with). */
static Instance *ours(fmi2Component c) {
    Instance *in = (Instance *)c;
    return in != NULL && in->magic == INSTANCE_MAGIC ? in : NULL;
}

/* The instance, if its slave can be called; otherwise it logs why and returns NULL. */
static Instance *callable(fmi2Component c, const char *function) {
    Instance *in = ours(c);
    if (in == NULL) return NULL;
    if (!Py_IsInitialized()) {
        emitf(in, fmi2Error, "%s: the Python interpreter has been finalized", function);
        return NULL;
    }
    return in;
}

/* slave.<method>(*argv[:n]); a new reference, or NULL with an exception set. GIL held. */
static PyObject *invoke(Instance *in, int method, PyObject *const *argv, size_t n) {
    PyObject *stack[4] = {in->slave, NULL, NULL, NULL};
    for (size_t i = 0; i < n && i < 3; i++) stack[i + 1] = argv[i];
    return PyObject_VectorcallMethod(in->names[method], stack, 1 + n, NULL);
}

/* The end of a call whose result is not used: its log, or its exception. GIL held. */
static fmi2Status finish(Instance *in, const char *function, PyObject *result) {
    if (result == NULL) return python_failed(in, function);
    Py_DECREF(result);
    drain_log(in);
    return fmi2OK;
}

/* The end of a call that succeeded: its log. GIL held. */
static fmi2Status succeeded(Instance *in) {
    drain_log(in);
    return fmi2OK;
}

static fmi2Status call_simple(fmi2Component c, const char *function, int method) {
    Instance *in = callable(c, function);
    if (in == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    fmi2Status status = finish(in, function, invoke(in, method, NULL, 0));
    PyGILState_Release(gil);
    return status;
}

/* [vr[0], ..., vr[nvr - 1]] as a list of ints; NULL with an exception set. */
static PyObject *vr_list(const fmi2ValueReference vr[], size_t nvr) {
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; list != NULL && i < nvr; i++) {
        PyObject *v = PyLong_FromUnsignedLong(vr[i]);
        if (v == NULL) Py_CLEAR(list);
        else PyList_SET_ITEM(list, (Py_ssize_t)i, v);
    }
    return list;
}

/* The slave's plan of kind READER or WRITER for these value references (a borrowed reference),
 * made at the first call with this array; NULL, with no exception set, when the slave makes
 * none or the table is full. A slave whose real_reader or real_writer is missing or fails is
 * called the plain way from then on (which reports any real problem). GIL held. */
static PyObject *real_plan(Instance *in, int kind, const fmi2ValueReference vr[], size_t nvr) {
    Plan *plans = in->plans[kind];
    for (int i = 0; i < in->n_plans[kind]; i++)
        if (plans[i].nvr == nvr && memcmp(plans[i].vr, vr, nvr * sizeof *vr) == 0)
            return plans[i].plan;
    if (in->no_plans || in->n_plans[kind] == N_PLANS) return NULL;
    PyObject *vrs = vr_list(vr, nvr), *plan = NULL;
    if (vrs != NULL) {
        plan = invoke(in, kind == READER ? M_REAL_READER : M_REAL_WRITER, &vrs, 1);
        Py_DECREF(vrs);
    }
    fmi2ValueReference *copy = plan != NULL ? malloc(nvr * sizeof *vr) : NULL;
    if (copy == NULL) {
        /* no such method (a plain pythonfmu slave), or it failed: the plain path from now on */
        in->no_plans = 1;
        PyErr_Clear();
        Py_XDECREF(plan);
        return NULL;
    }
    memcpy(copy, vr, nvr * sizeof *vr);
    plans[in->n_plans[kind]++] = (Plan){nvr, copy, plan};
    return plan;
}

/* The value at index i of an FMI array as a Python object (new reference, or NULL with an
 * exception set). */
typedef PyObject *(*ToPython)(const void *values, size_t i);

static PyObject *real_to_python(const void *values, size_t i) {
    return PyFloat_FromDouble(((const fmi2Real *)values)[i]);
}
static PyObject *integer_to_python(const void *values, size_t i) {
    return PyLong_FromLong(((const fmi2Integer *)values)[i]);
}
static PyObject *boolean_to_python(const void *values, size_t i) {
    return PyBool_FromLong(((const fmi2Boolean *)values)[i] != fmi2False);
}
static PyObject *string_to_python(const void *values, size_t i) {
    const fmi2String s = ((const fmi2String *)values)[i];
    if (s == NULL) {
        PyErr_Format(PyExc_ValueError, "value %zu is a NULL string", i);
        return NULL;
    }
    return PyUnicode_FromString(s);
}

/* The instance for a get or set of nvr values, or NULL with *status the answer: fmi2Error for
 * a bad call (logged), fmi2OK when there is nothing to do (nvr = 0). */
static Instance *value_call(fmi2Component c, const char *function, const fmi2ValueReference vr[],
                            size_t nvr, const void *values, fmi2Status *status) {
    Instance *in = callable(c, function);
    *status = in != NULL && nvr == 0 ? fmi2OK : fmi2Error;
    if (in == NULL || nvr == 0) return NULL;
    if (vr == NULL || values == NULL) {
        emitf(in, fmi2Error, "%s: NULL value references or values", function);
        return NULL;
    }
    return in;
}

/* fmi2Set<Type>: slave.set_<type>(vrs, values). */
static fmi2Status set_values(fmi2Component c, const char *function, int method,
                             const fmi2ValueReference vr[], size_t nvr, const void *values,
                             ToPython convert) {
    fmi2Status status;
    Instance *in = value_call(c, function, vr, nvr, values, &status);
    if (in == NULL) return status;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject *plan = method == M_SET_REAL ? real_plan(in, WRITER, vr, nvr) : NULL;
    PyObject *args[2] = {plan != NULL ? NULL : vr_list(vr, nvr), PyList_New((Py_ssize_t)nvr)};
    PyObject *result = NULL;
    if ((plan != NULL || args[0] != NULL) && args[1] != NULL) {
        size_t i = 0;
        for (; i < nvr; i++) {
            PyObject *v = convert(values, i);
            if (v == NULL) break;
            PyList_SET_ITEM(args[1], (Py_ssize_t)i, v);
        }
        if (i == nvr && plan != NULL) {
            Py_INCREF(plan); /* the call cannot free it, whatever it does */
            result = PyObject_CallOneArg(plan, args[1]);
            Py_DECREF(plan);
        } else if (i == nvr) {
            result = invoke(in, method, args, 2);
        }
    }
    Py_XDECREF(args[0]);
    Py_XDECREF(args[1]);
    status = finish(in, function, result);
    PyGILState_Release(gil);
    return status;
}

/* slave.get_<type>(vrs) as a sequence of nvr items (PySequence_Fast), or NULL with an
 * exception set. GIL held. */
static PyObject *get_values(Instance *in, int method, const fmi2ValueReference vr[],
                            size_t nvr) {
    PyObject *result, *plan = method == M_GET_REAL ? real_plan(in, READER, vr, nvr) : NULL;
    if (plan != NULL) {
        Py_INCREF(plan);
        result = PyObject_CallNoArgs(plan);
        Py_DECREF(plan);
    } else {
        PyObject *vrs = vr_list(vr, nvr);
        if (vrs == NULL) return NULL;
        result = invoke(in, method, &vrs, 1);
        Py_DECREF(vrs);
    }
    if (result == NULL) return NULL;
    PyObject *seq = PySequence_Fast(result, "the getter did not return a sequence");
    Py_DECREF(result);
    if (seq != NULL && (size_t)PySequence_Fast_GET_SIZE(seq) != nvr) {
        PyErr_Format(PyExc_ValueError, "%s returned %zd values for %zu value references",
                     METHOD_NAMES[method], PySequence_Fast_GET_SIZE(seq), nvr);
        Py_CLEAR(seq);
    }
    return seq;
}

/* Stores item as values[i]; 0, or -1 with an exception set. */
typedef int (*FromPython)(PyObject *item, void *values, size_t i);

static int real_from_python(PyObject *item, void *values, size_t i) {
    double v = PyFloat_AsDouble(item);
    if (v == -1.0 && PyErr_Occurred()) return -1;
    ((fmi2Real *)values)[i] = v;
    return 0;
}
static int integer_from_python(PyObject *item, void *values, size_t i) {
    long v = PyLong_AsLong(item);
    if (v == -1 && PyErr_Occurred()) return -1;
    if (v < INT_MIN || v > INT_MAX) {
        PyErr_Format(PyExc_OverflowError, "value %ld does not fit an fmi2Integer", v);
        return -1;
    }
    ((fmi2Integer *)values)[i] = (fmi2Integer)v;
    return 0;
}
static int boolean_from_python(PyObject *item, void *values, size_t i) {
    int v = PyObject_IsTrue(item);
    if (v < 0) return -1;
    ((fmi2Boolean *)values)[i] = v ? fmi2True : fmi2False;
    return 0;
}

/* fmi2GetReal, fmi2GetInteger, fmi2GetBoolean. */
static fmi2Status get_numbers(fmi2Component c, const char *function, int method,
                              const fmi2ValueReference vr[], size_t nvr, void *values,
                              FromPython convert) {
    fmi2Status status;
    Instance *in = value_call(c, function, vr, nvr, values, &status);
    if (in == NULL) return status;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject *seq = get_values(in, method, vr, nvr);
    if (seq == NULL) {
        status = python_failed(in, function);
    } else {
        PyObject **items = PySequence_Fast_ITEMS(seq);
        size_t i = 0;
        while (i < nvr && convert(items[i], values, i) == 0) i++;
        Py_DECREF(seq);
        status = i == nvr ? succeeded(in)
                          : python_failed(in, function);
    }
    PyGILState_Release(gil);
    return status;
}

/* ------------------------------------------------------------------------------------------ */
/* Instantiation                                                                              */
/* ------------------------------------------------------------------------------------------ */

static int hex_digit(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The folder of a resource location: "file:///path", "file://localhost/path" or
 * "file:/path", percent-decoded and without a trailing '/'; a plain absolute path is taken
 * as it is. NULL if it is neither (or out of memory). */
static char *resource_folder(const char *location) {
    if (location == NULL) return NULL;
    const char *p = location;
    if (strncmp(p, "file:", 5) == 0) {
        p += 5;
        if (strncmp(p, "//", 2) == 0) {
            p += 2;
            if (strncmp(p, "localhost/", 10) == 0) p += 9;
        }
    }
    if (*p != '/') return NULL;
    char *path = malloc(strlen(p) + 1), *q = path;
    if (path == NULL) return NULL;
    for (; *p; p++) {
        int hi, lo;
        if (*p == '%' && (hi = hex_digit(p[1])) >= 0 && (lo = hex_digit(p[2])) >= 0) {
            *q++ = (char)(hi * 16 + lo);
            p += 2;
        } else {
            *q++ = *p;
        }
    }
    *q = '\0';
    while (q - path > 1 && q[-1] == '/') *--q = '\0';
    return path;
}

/* Starts the interpreter unless the process has one; 0, or -1 (logged). */
static int start_python(Instance *in) {
    int rc = 0;
    pthread_mutex_lock(&start_lock);
    if (!Py_IsInitialized()) {
        if (start_failed || started_here) {
            /* started and since finalized (only at exit), or failed to start: Python cannot
             * be started twice in one process (numpy refuses to load again) */
            emit(in, fmi2Error, NULL, "fmi2Instantiate: Python cannot be started again");
            rc = -1;
        } else {
            PyConfig config;
            PyConfig_InitPythonConfig(&config);
            /* a library inside someone else's process does not take over SIGINT */
            config.install_signal_handlers = 0;
            PyStatus status = PyStatus_Ok();
#ifdef MORPHSIM_PYTHON_HOME
            /* The interpreter this binary was built against, whatever "python3" comes first
             * on the host's PATH (the default search); PYTHONHOME, if set, still wins. */
            if (getenv("PYTHONHOME") == NULL)
                status = PyConfig_SetBytesString(&config, &config.home, MORPHSIM_PYTHON_HOME);
#endif
            if (!PyStatus_Exception(status)) status = Py_InitializeFromConfig(&config);
            PyConfig_Clear(&config);
            if (PyStatus_Exception(status)) {
                start_failed = 1;
                emitf(in, fmi2Error, "fmi2Instantiate: Python could not start: %s%s%s",
                      status.func != NULL ? status.func : "", status.func != NULL ? ": " : "",
                      status.err_msg != NULL ? status.err_msg : "(no message)");
                rc = -1;
            } else {
                started_here = 1;
                start_thread = pthread_self();
                /* release the GIL: every call takes it with PyGILState_Ensure, on any thread */
                main_state = PyEval_SaveThread();
            }
        }
    }
    pthread_mutex_unlock(&start_lock);
    return rc;
}

static void register_finalizer(void) {
    pthread_mutex_lock(&start_lock);
    if (started_here && !finalizer_registered) finalizer_registered = atexit(finalize_python) == 0;
    pthread_mutex_unlock(&start_lock);
}

/* The module name in resources/slavemodule.txt (its first line); NULL with an exception set. */
static PyObject *slave_module_name(const char *resources) {
    size_t n = strlen(resources) + sizeof "/slavemodule.txt";
    char *file = malloc(n);
    if (file == NULL) return PyErr_NoMemory();
    snprintf(file, n, "%s/slavemodule.txt", resources);
    PyObject *name = NULL;
    FILE *f = fopen(file, "r");
    if (f == NULL) {
        PyErr_SetFromErrnoWithFilename(PyExc_OSError, file);
    } else {
        char line[512];
        if (fgets(line, sizeof line, f) == NULL) line[0] = '\0';
        fclose(f);
        size_t len = strcspn(line, "\r\n");
        while (len > 0 && (line[len - 1] == ' ' || line[len - 1] == '\t')) len--;
        line[len] = '\0';
        if (len == 0) PyErr_Format(PyExc_ValueError, "%s names no module", file);
        else name = PyUnicode_DecodeFSDefault(line);
    }
    free(file);
    return name;
}

/* Whether the module was imported from a file inside folder. */
static int imported_from(PyObject *module, PyObject *folder) {
    PyObject *file = PyObject_GetAttrString(module, "__file__");
    if (file == NULL || !PyUnicode_Check(file)) {
        PyErr_Clear();
        Py_XDECREF(file);
        return 0;
    }
    PyObject *prefix = PyUnicode_FromFormat("%U/", folder);
    int inside = prefix != NULL && PyUnicode_Tailmatch(file, prefix, 0, PY_SSIZE_T_MAX, -1) == 1;
    PyErr_Clear();
    Py_XDECREF(prefix);
    Py_DECREF(file);
    return inside;
}

/* The slave module, imported from folder. A module of that name imported before from
 * another folder (a host that unpacks the same FMU twice, into temporary folders it deletes)
 * is dropped from sys.modules and imported again from this one, so the instance runs the
 * code of the FMU being instantiated; morphsim's slave scripts then reload their bundled
 * package too (build_fmus.py, SCRIPT). NULL with an exception set. */
static PyObject *import_slave_module(PyObject *name, PyObject *folder) {
    PyObject *module = PyImport_Import(name);
    if (module == NULL || imported_from(module, folder)) return module;
    Py_DECREF(module);
    PyObject *modules = PyImport_GetModuleDict(); /* borrowed */
    if (PyDict_DelItem(modules, name) != 0) PyErr_Clear();
    module = PyImport_Import(name);
    if (module != NULL && !imported_from(module, folder)) {
        PyErr_Format(PyExc_ImportError, "module %U was not imported from %U (sys.path[0])", name,
                     folder);
        Py_CLEAR(module);
    }
    return module;
}

/* The slave class: the subclass of pythonfmu's Fmi2Slave that the module defines (its
 * __module__ is the module), else one it imports; of several, the most derived (longest
 * __mro__, as pythonfmu picks the deepest). Two equally derived candidates are an error, not
 * a guess. A new reference, or NULL with an exception set. */
static PyObject *find_slave_class(PyObject *module) {
    PyObject *base_module = PyImport_ImportModule("pythonfmu.fmi2slave");
    PyObject *base = base_module ? PyObject_GetAttrString(base_module, "Fmi2Slave") : NULL;
    Py_XDECREF(base_module);
    if (base != NULL && !PyType_Check(base)) {
        PyErr_SetString(PyExc_TypeError, "pythonfmu.fmi2slave.Fmi2Slave is not a class");
        Py_CLEAR(base);
    }
    if (base == NULL) return NULL;
    PyObject *module_name = PyModule_GetNameObject(module);
    /* a copy of the module's values: looking at them must not meet a dict that changes */
    PyObject *values = module_name != NULL ? PyDict_Values(PyModule_GetDict(module)) : NULL;
    PyObject *best = NULL, *tie = NULL;
    Py_ssize_t best_rank = -1;
    for (Py_ssize_t i = 0; values != NULL && i < PyList_GET_SIZE(values); i++) {
        PyObject *value = PyList_GET_ITEM(values, i);
        /* a real subclass (its MRO holds Fmi2Slave), not an ABC's registered virtual one */
        if (!PyType_Check(value) || value == base ||
            !PyType_IsSubtype((PyTypeObject *)value, (PyTypeObject *)base))
            continue;
        PyObject *owner = PyObject_GetAttrString(value, "__module__");
        int own = owner != NULL && PyObject_RichCompareBool(owner, module_name, Py_EQ) == 1;
        Py_XDECREF(owner);
        PyErr_Clear();
        PyObject *mro = ((PyTypeObject *)value)->tp_mro;
        Py_ssize_t depth = mro != NULL ? PyTuple_GET_SIZE(mro) : 0;
        Py_ssize_t rank = own * 100000 + depth;
        if (rank > best_rank) {
            best = value, best_rank = rank, tie = NULL;
        } else if (rank == best_rank && value != best) {
            tie = value;
        }
    }
    PyObject *found = NULL;
    if (values == NULL) {
        /* the exception is set */
    } else if (best == NULL) {
        PyErr_Format(PyExc_TypeError, "module %U has no subclass of pythonfmu.Fmi2Slave",
                     module_name);
    } else if (tie != NULL) {
        PyErr_Format(PyExc_TypeError,
                     "module %U has two candidate slave classes, %R and %R: which is meant?",
                     module_name, best, tie);
    } else {
        found = Py_NewRef(best);
    }
    Py_XDECREF(values);
    Py_XDECREF(module_name);
    Py_DECREF(base);
    return found;
}

/* A new slave from in->cls and in->kwargs, and its log queue; 0, or -1 with an exception
 * set (nothing changed in in). GIL held. */
static int make_slave(Instance *in, PyObject **slave, PyObject **queue) {
    PyObject *no_args = PyTuple_New(0);
    *slave = no_args != NULL ? PyObject_Call(in->cls, no_args, in->kwargs) : NULL;
    Py_XDECREF(no_args);
    if (*slave == NULL) return -1;
    PyObject *stack[1] = {*slave};
    *queue = PyObject_VectorcallMethod(in->names[M_GET_LOG_QUEUE], stack, 1, NULL);
    if (*queue != NULL && !PyList_Check(*queue)) {
        PyErr_Format(PyExc_TypeError, "_get_log_queue() returned %R, not a list", *queue);
        Py_CLEAR(*queue);
    }
    if (*queue == NULL) {
        Py_CLEAR(*slave);
        return -1;
    }
    return 0;
}

/* Everything Python between the interpreter and a running slave; 0, or -1 with an exception
 * set (what was made is released by release_python). GIL held. */
static int load_slave(Instance *in, int visible) {
    for (int i = 0; i < N_NAMES; i++) {
        in->names[i] = PyUnicode_InternFromString(METHOD_NAMES[i]);
        if (in->names[i] == NULL) return -1;
    }
    PyObject *folder = PyUnicode_DecodeFSDefault(in->resources);
    if (folder == NULL) return -1;
    int rc = -1;
    PyObject *name = NULL, *module = NULL;
    PyObject *path = PySys_GetObject("path"); /* borrowed */
    if (path == NULL || !PyList_Check(path)) {
        PyErr_SetString(PyExc_RuntimeError, "sys.path is not a list");
        goto done;
    }
    /* first on sys.path, so that the FMU's own modules are found before any others */
    if (PyList_GET_SIZE(path) == 0 ||
        PyObject_RichCompareBool(PyList_GET_ITEM(path, 0), folder, Py_EQ) != 1) {
        PyErr_Clear();
        if (PyList_Insert(path, 0, folder) != 0) goto done;
    }
    if ((name = slave_module_name(in->resources)) == NULL) goto done;
    if ((module = import_slave_module(name, folder)) == NULL) goto done;
    if ((in->cls = find_slave_class(module)) == NULL) goto done;
    in->kwargs = Py_BuildValue("{s:s,s:O,s:O}", "instance_name", in->name, "resources", folder,
                               "visible", visible ? Py_True : Py_False);
    if (in->kwargs == NULL) goto done;
    rc = make_slave(in, &in->slave, &in->log_queue);
done:
    Py_XDECREF(module);
    Py_XDECREF(name);
    Py_DECREF(folder);
    return rc;
}

/* Forgets the slave's plans (the slave is replaced or released). GIL held. */
static void forget_plans(Instance *in) {
    for (int k = 0; k < 2; k++) {
        for (int i = 0; i < in->n_plans[k]; i++) {
            Py_CLEAR(in->plans[k][i].plan);
            free(in->plans[k][i].vr);
        }
        in->n_plans[k] = 0;
    }
    in->no_plans = 0;
}

/* Releases the instance's Python objects, each once. GIL held. */
static void release_python(Instance *in) {
    forget_plans(in);
    Py_CLEAR(in->log_queue);
    Py_CLEAR(in->slave);
    Py_CLEAR(in->kwargs);
    Py_CLEAR(in->cls);
    for (int i = 0; i < N_NAMES; i++) Py_CLEAR(in->names[i]);
}

/* Frees the instance's C memory (its Python objects are released already, or gone with a
 * finalized interpreter). */
static void destroy(Instance *in) {
    for (int k = 0; k < 2; k++) /* left only by a finalized interpreter, which took the plans */
        for (int i = 0; i < in->n_plans[k]; i++) free(in->plans[k][i].vr);
    for (size_t i = 0; i < in->n_categories; i++) free(in->categories[i]);
    free(in->categories);
    free(in->strings);
    free(in->resources);
    free(in->name);
    in->magic = 0;
    free(in);
}

/* ------------------------------------------------------------------------------------------ */
/* FMI 2.0: common functions                                                                  */
/* ------------------------------------------------------------------------------------------ */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    /* The GUID is not checked: pythonfmu's Fmi2Slave has no fixed one to compare it with (it
     * makes a new one at each construction). */
    (void)fmuGUID;
    if (functions == NULL) return NULL;
    Instance *in = calloc(1, sizeof *in);
    if (in == NULL) return NULL;
    in->magic = INSTANCE_MAGIC;
    in->callbacks = *functions;
    in->logging_on = loggingOn != fmi2False;
    in->last_successful_time = NAN;
    in->name = copy_string(instanceName);
    if (in->name == NULL) {
        destroy(in);
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        emit(in, fmi2Error, NULL, "fmi2Instantiate: this FMU is for co-simulation only");
        destroy(in);
        return NULL;
    }
    in->resources = resource_folder(fmuResourceLocation);
    if (in->resources == NULL) {
        emitf(in, fmi2Error, "fmi2Instantiate: the resource location %s is not a file URI",
              fmuResourceLocation != NULL ? fmuResourceLocation : "(NULL)");
        destroy(in);
        return NULL;
    }
    if (start_python(in) != 0) {
        destroy(in);
        return NULL;
    }
    PyGILState_STATE gil = PyGILState_Ensure();
    int ok = load_slave(in, visible != fmi2False) == 0;
    if (ok) {
        count_alive(+1);
        in->counted = 1;
        drain_log(in); /* what the constructor logged */
    } else {
        python_failed(in, "fmi2Instantiate");
        release_python(in);
    }
    PyGILState_Release(gil);
    register_finalizer(); /* now that the slave's modules have loaded their libraries */
    if (!ok) {
        destroy(in);
        return NULL;
    }
    return in;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *in = ours(c);
    if (in == NULL) return;
    if (Py_IsInitialized()) {
        PyGILState_STATE gil = PyGILState_Ensure();
        drain_log(in);
        release_python(in);
        if (in->counted) count_alive(-1);
        PyGILState_Release(gil);
    } else if (in->counted) {
        atomic_fetch_sub(&held, 1); /* the finalized interpreter took the objects with it */
    }
    destroy(in);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Instance *in = ours(c);
    if (in == NULL) return fmi2Error;
    if (nCategories > 0 && categories == NULL) {
        emit(in, fmi2Error, NULL, "fmi2SetDebugLogging: NULL categories");
        return fmi2Error;
    }
    char **copy = nCategories > 0 ? calloc(nCategories, sizeof *copy) : NULL;
    if (nCategories > 0 && copy == NULL) return fmi2Error;
    for (size_t i = 0; i < nCategories; i++) {
        if ((copy[i] = copy_string(categories[i])) == NULL) {
            for (size_t j = 0; j < i; j++) free(copy[j]);
            free(copy);
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < in->n_categories; i++) free(in->categories[i]);
    free(in->categories);
    in->categories = copy;
    in->n_categories = nCategories;
    in->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    static const char function[] = "fmi2SetupExperiment";
    Instance *in = callable(c, function);
    if (in == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    /* setup_experiment(start_time, stop_time or None, tolerance or None) */
    PyObject *args[3] = {
        PyFloat_FromDouble(startTime),
        stopTimeDefined ? PyFloat_FromDouble(stopTime) : Py_NewRef(Py_None),
        toleranceDefined ? PyFloat_FromDouble(tolerance) : Py_NewRef(Py_None),
    };
    PyObject *result = args[0] && args[1] && args[2] ? invoke(in, M_SETUP_EXPERIMENT, args, 3)
                                                     : NULL;
    for (int i = 0; i < 3; i++) Py_XDECREF(args[i]);
    fmi2Status status = finish(in, function, result);
    if (status == fmi2OK) in->last_successful_time = startTime;
    PyGILState_Release(gil);
    return status;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return call_simple(c, "fmi2EnterInitializationMode", M_ENTER_INITIALIZATION_MODE);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    return call_simple(c, "fmi2ExitInitializationMode", M_EXIT_INITIALIZATION_MODE);
}

fmi2Status fmi2Terminate(fmi2Component c) {
    return call_simple(c, "fmi2Terminate", M_TERMINATE);
}

/* A new slave constructed as fmi2Instantiate did (pythonfmu resets this way); the old one is
 * released. If construction fails the old slave is kept and fmi2Error returned. */
fmi2Status fmi2Reset(fmi2Component c) {
    Instance *in = callable(c, "fmi2Reset");
    if (in == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    drain_log(in); /* the old slave's last words */
    PyObject *slave, *queue;
    fmi2Status status;
    if (make_slave(in, &slave, &queue) != 0) {
        status = python_failed(in, "fmi2Reset");
    } else {
        forget_plans(in); /* they are the old slave's */
        Py_SETREF(in->slave, slave);
        Py_SETREF(in->log_queue, queue);
        in->terminated = 0;
        in->last_successful_time = NAN;
        free(in->strings);
        in->strings = NULL;
        drain_log(in);
        status = fmi2OK;
    }
    PyGILState_Release(gil);
    return status;
}

/* ------------------------------------------------------------------------------------------ */
/* Getting and setting values                                                                 */
/* ------------------------------------------------------------------------------------------ */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    return get_numbers(c, "fmi2GetReal", M_GET_REAL, vr, nvr, value, real_from_python);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    return get_numbers(c, "fmi2GetInteger", M_GET_INTEGER, vr, nvr, value, integer_from_python);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    return get_numbers(c, "fmi2GetBoolean", M_GET_BOOLEAN, vr, nvr, value, boolean_from_python);
}

/* The strings are copied into one buffer of the instance, valid until its next
 * fmi2GetString (or fmi2Reset, fmi2FreeInstance). */
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    static const char function[] = "fmi2GetString";
    fmi2Status status;
    Instance *in = value_call(c, function, vr, nvr, value, &status);
    if (in == NULL) return status;
    PyGILState_STATE gil = PyGILState_Ensure();
    status = fmi2Error;
    PyObject *seq = get_values(in, M_GET_STRING, vr, nvr);
    if (seq == NULL) {
        status = python_failed(in, function);
        goto done;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    size_t total = 0;
    for (size_t i = 0; i < nvr; i++) {
        Py_ssize_t n;
        if (PyUnicode_AsUTF8AndSize(items[i], &n) == NULL) break;
        total += (size_t)n + 1;
    }
    char *buffer = PyErr_Occurred() ? NULL : malloc(total > 0 ? total : 1);
    if (buffer == NULL) {
        if (!PyErr_Occurred()) PyErr_NoMemory();
        Py_DECREF(seq);
        status = python_failed(in, function);
        goto done;
    }
    char *p = buffer;
    for (size_t i = 0; i < nvr; i++) {
        Py_ssize_t n;
        const char *s = PyUnicode_AsUTF8AndSize(items[i], &n);
        memcpy(p, s, (size_t)n + 1);
        value[i] = p;
        p += n + 1;
    }
    Py_DECREF(seq);
    free(in->strings);
    in->strings = buffer;
    status = succeeded(in);
done:
    PyGILState_Release(gil);
    return status;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    return set_values(c, "fmi2SetReal", M_SET_REAL, vr, nvr, value, real_to_python);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    return set_values(c, "fmi2SetInteger", M_SET_INTEGER, vr, nvr, value, integer_to_python);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    return set_values(c, "fmi2SetBoolean", M_SET_BOOLEAN, vr, nvr, value, boolean_to_python);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    return set_values(c, "fmi2SetString", M_SET_STRING, vr, nvr, value, string_to_python);
}

/* ------------------------------------------------------------------------------------------ */
/* FMU state                                                                                  */
/* ------------------------------------------------------------------------------------------ */

static State *our_state(Instance *in, fmi2FMUstate s, const char *function) {
    State *state = (State *)s;
    if (state == NULL || state->magic != STATE_MAGIC) {
        emitf(in, fmi2Error, "%s: not an FMU state of this FMU", function);
        return NULL;
    }
    return state;
}

/* A new State holding object (a reference taken over); NULL with an exception set. */
static State *new_state(PyObject *object) {
    State *state = calloc(1, sizeof *state);
    if (state == NULL) {
        Py_DECREF(object);
        PyErr_NoMemory();
        return NULL;
    }
    state->magic = STATE_MAGIC;
    state->state = object;
    count_alive(+1); /* a Python object that must outlive nothing: counted like an instance */
    return state;
}

/* Puts object (a reference taken over) into old, or into a new State stored in *FMUstate.
 * GIL held. */
static fmi2Status keep_state(Instance *in, fmi2FMUstate *FMUstate, State *old, PyObject *object,
                             const char *function) {
    if (old != NULL) {
        Py_SETREF(old->state, object);
        Py_CLEAR(old->bytes);
        return succeeded(in);
    }
    State *state = new_state(object);
    if (state == NULL) return python_failed(in, function);
    *FMUstate = state;
    return succeeded(in);
}

/* slave._get_fmu_state(). As the standard says, a state passed in (*FMUstate not NULL, made
 * by this layer) is overwritten rather than a new one made. */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    static const char function[] = "fmi2GetFMUstate";
    Instance *in = callable(c, function);
    if (in == NULL) return fmi2Error;
    if (FMUstate == NULL) {
        emitf(in, fmi2Error, "%s: NULL FMUstate pointer", function);
        return fmi2Error;
    }
    State *old = NULL;
    if (*FMUstate != NULL && (old = our_state(in, *FMUstate, function)) == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject *object = invoke(in, M_GET_FMU_STATE, NULL, 0);
    fmi2Status status = object != NULL ? keep_state(in, FMUstate, old, object, function)
                                       : python_failed(in, function);
    PyGILState_Release(gil);
    return status;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    static const char function[] = "fmi2SetFMUstate";
    Instance *in = callable(c, function);
    if (in == NULL) return fmi2Error;
    State *state = our_state(in, FMUstate, function);
    if (state == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    fmi2Status status = finish(in, function, invoke(in, M_SET_FMU_STATE, &state->state, 1));
    PyGILState_Release(gil);
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Instance *in = ours(c);
    if (in == NULL) return fmi2Error;
    if (FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    State *state = our_state(in, *FMUstate, "fmi2FreeFMUstate");
    if (state == NULL) return fmi2Error;
    if (Py_IsInitialized()) {
        PyGILState_STATE gil = PyGILState_Ensure();
        Py_CLEAR(state->state);
        Py_CLEAR(state->bytes);
        count_alive(-1);
        PyGILState_Release(gil);
    } else {
        atomic_fetch_sub(&held, 1);
    }
    state->magic = 0;
    free(state);
    *FMUstate = NULL;
    return fmi2OK;
}

/* The state's serialization, slave._fmu_state_to_bytes(state), kept in the State until
 * fmi2SerializeFMUstate has copied it (the host asks for its size first); 0, or -1 with an
 * exception set. GIL held. */
static int serialize(Instance *in, State *state) {
    if (state->bytes != NULL) return 0;
    PyObject *bytes = invoke(in, M_STATE_TO_BYTES, &state->state, 1);
    if (bytes != NULL && !PyBytes_Check(bytes)) {
        PyErr_Format(PyExc_TypeError, "_fmu_state_to_bytes returned %R, not bytes",
                     Py_TYPE(bytes));
        Py_CLEAR(bytes);
    }
    state->bytes = bytes;
    return bytes != NULL ? 0 : -1;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    static const char function[] = "fmi2SerializedFMUstateSize";
    Instance *in = callable(c, function);
    if (in == NULL) return fmi2Error;
    State *state = our_state(in, FMUstate, function);
    if (state == NULL || size == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    fmi2Status status;
    if (serialize(in, state) != 0) {
        status = python_failed(in, function);
    } else {
        *size = (size_t)PyBytes_GET_SIZE(state->bytes);
        status = succeeded(in);
    }
    PyGILState_Release(gil);
    return status;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    static const char function[] = "fmi2SerializeFMUstate";
    Instance *in = callable(c, function);
    if (in == NULL) return fmi2Error;
    State *state = our_state(in, FMUstate, function);
    if (state == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    fmi2Status status;
    if (serialize(in, state) != 0) {
        status = python_failed(in, function);
    } else {
        size_t n = (size_t)PyBytes_GET_SIZE(state->bytes);
        if (size < n || (n > 0 && serializedState == NULL)) {
            emitf(in, fmi2Error, "%s: the state takes %zu bytes, the buffer holds %zu", function,
                  n, size);
            status = fmi2Error;
        } else {
            if (n > 0) memcpy(serializedState, PyBytes_AS_STRING(state->bytes), n);
            Py_CLEAR(state->bytes); /* copied out: no need to keep it */
            status = succeeded(in);
        }
    }
    PyGILState_Release(gil);
    return status;
}

/* slave._fmu_state_from_bytes(bytes). Like fmi2GetFMUstate (and as fmpy's deSerializeFMUstate
 * expects when it is given a state to reuse), a state passed in is overwritten; with
 * *FMUstate NULL a new one is made. */
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    static const char function[] = "fmi2DeSerializeFMUstate";
    Instance *in = callable(c, function);
    if (in == NULL) return fmi2Error;
    if (FMUstate == NULL || (size > 0 && serializedState == NULL) ||
        size > (size_t)PY_SSIZE_T_MAX) {
        emitf(in, fmi2Error, "%s: NULL FMUstate pointer or bytes", function);
        return fmi2Error;
    }
    State *old = NULL;
    if (*FMUstate != NULL && (old = our_state(in, *FMUstate, function)) == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    fmi2Status status;
    PyObject *bytes = PyBytes_FromStringAndSize(serializedState, (Py_ssize_t)size);
    PyObject *object = bytes != NULL ? invoke(in, M_STATE_FROM_BYTES, &bytes, 1) : NULL;
    Py_XDECREF(bytes);
    status = object != NULL ? keep_state(in, FMUstate, old, object, function)
                            : python_failed(in, function);
    PyGILState_Release(gil);
    return status;
}

/* ------------------------------------------------------------------------------------------ */
/* What the FMU does not support, and co-simulation                                           */
/* ------------------------------------------------------------------------------------------ */

static fmi2Status unsupported(fmi2Component c, const char *function) {
    Instance *in = ours(c);
    if (in != NULL) emitf(in, fmi2Error, "%s is not supported by this FMU", function);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown_ref, (void)nUnknown, (void)vKnown_ref, (void)nKnown, (void)dvKnown;
    (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

/* slave.do_step(t, h): True is fmi2OK (the last successful time is t + h); False is
 * fmi2Discard, the slave wants to stop: fmi2GetBooleanStatus(fmi2Terminated) then says true
 * and the last successful time is t (pythonfmu's meaning, which morphsim's master reads). */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    static const char function[] = "fmi2DoStep";
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *in = callable(c, function);
    if (in == NULL) return fmi2Error;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject *args[2] = {PyFloat_FromDouble(currentCommunicationPoint),
                         PyFloat_FromDouble(communicationStepSize)};
    PyObject *result = args[0] && args[1] ? invoke(in, M_DO_STEP, args, 2) : NULL;
    Py_XDECREF(args[0]);
    Py_XDECREF(args[1]);
    int ok = result != NULL ? PyObject_IsTrue(result) : -1;
    Py_XDECREF(result);
    fmi2Status status;
    if (ok < 0) {
        status = python_failed(in, function);
    } else {
        drain_log(in);
        if (ok) {
            in->last_successful_time = currentCommunicationPoint + communicationStepSize;
            status = fmi2OK;
        } else {
            in->last_successful_time = currentCommunicationPoint;
            in->terminated = 1;
            status = fmi2Discard;
        }
    }
    PyGILState_Release(gil);
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStatus");
}

static fmi2Status no_status(fmi2Component c, const char *function) {
    Instance *in = ours(c);
    if (in == NULL) return fmi2Error;
    emitf(in, fmi2Discard, "%s: this FMU has no such status", function);
    return fmi2Discard;
}

/* The instance when s is the one kind the status function answers, else NULL with *status the
 * answer (fmi2Error for a bad call, fmi2Discard for a kind this FMU does not have). */
static Instance *status_query(fmi2Component c, const void *value, fmi2StatusKind s,
                              fmi2StatusKind answered, const char *function, fmi2Status *status) {
    Instance *in = ours(c);
    if (in == NULL || value == NULL) {
        *status = fmi2Error;
        return NULL;
    }
    if (s != answered) {
        *status = no_status(c, function);
        return NULL;
    }
    return in;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    fmi2Status status;
    Instance *in = status_query(c, value, s, fmi2LastSuccessfulTime, "fmi2GetRealStatus", &status);
    if (in == NULL) return status;
    *value = in->last_successful_time;
    return fmi2OK;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    fmi2Status status;
    Instance *in = status_query(c, value, s, fmi2Terminated, "fmi2GetBooleanStatus", &status);
    if (in == NULL) return status;
    *value = in->terminated ? fmi2True : fmi2False;
    return fmi2OK;
}

/* The kinds of status this FMU does not have. */
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s, (void)value;
    return no_status(c, "fmi2GetStringStatus");
}
