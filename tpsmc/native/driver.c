/* The compiled closed-loop driver of the studies (tpsmc.sweep.fast): the
 * controller and plant FMUs of tpsmc.cosim.closed_loop driven through their own FMI
 * 2.0 functions, with no Python in the step loop.
 *
 * It dlopens the two FMU binaries (extracted by the caller), instantiates each
 * once, and runs one closed loop per call of tpsmc_driver_run (or a block of them per
 * call of tpsmc_driver_run_block, each run's start values a row of a matrix): fmi2Reset, the
 * start values, fmi2SetupExperiment, initialization, then the Gauss-Seidel loop
 * of tpsmc.cosim.master for the wiring of tpsmc.runtime.variables.closed_loop_wiring (the
 * value references are given by the caller, read from the model descriptions):
 *
 *   after initialization: read the plant's outputs (x(t0), ...)
 *   for k = 0..N, t_k = t0 + k h:
 *       controller.x <- plant.x; read the controller's outputs (u, ...)
 *       plant.u <- controller.u
 *       record row k (every `every` rows, and the last)
 *       k == N: read the controller's final outputs (the metrics), stop
 *       fmi2DoStep(controller, t_k, h); fmi2DoStep(plant, t_k, h)
 *       read the plant's outputs (x(t_k+1), ...)
 *   fmi2Terminate both
 *
 * which is what tpsmc.cosim.master.CoSimulation does for this loop (the controller,
 * whose u feeds through, is exchanged first; the plant's outputs are read after
 * its step).  A failing call stops the run: its unit, call, time and status are
 * returned, and the messages the units logged (status, category, text) are kept
 * for the caller.  The master also reads the controller's outputs once right
 * after initialization, before any input is set; the driver does not (it could
 * only fail, e.g. for a plant whose domain excludes x = 0).
 *
 * Plain C99 + POSIX dlopen (the FMI function table of fmi_host.h, shared with the C
 * test hosts); no global mutable state (many drivers per process).
 */
#define _POSIX_C_SOURCE 199309L
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"
#include "fmi_host.h"

#if defined(__GNUC__)
#define EXPORT __attribute__((visibility("default")))
#else
#define EXPORT
#endif

#define N_UNITS 2          /* 0: controller, 1: plant */
#define MAX_MESSAGES 32    /* kept per unit and run (the last ones) */
#define MESSAGE_SIZE 2048
#define CATEGORY_SIZE 64

/* the calls a run can fail in (tpsmc.sweep.fast.CALLS, same order) */
enum {
    CALL_NONE = 0, CALL_RESET, CALL_SETUP, CALL_SET_REAL, CALL_SET_INTEGER,
    CALL_SET_BOOLEAN, CALL_ENTER_INIT, CALL_EXIT_INIT, CALL_GET_REAL, CALL_DO_STEP,
    CALL_INSTANTIATE
};

typedef struct {
    int status;
    char category[CATEGORY_SIZE];
    char text[MESSAGE_SIZE];
} Message;

typedef struct Driver Driver;

typedef struct {
    Driver *driver;
    int index;
    char name[32];
    char guid[128];
    char resources[1024];
    Fmi2Functions fn;
    fmi2Component c;
    int initialized;        /* between EnterInitializationMode and Terminate */
    fmi2CallbackFunctions callbacks;
    Message messages[MAX_MESSAGES];
    long n_messages;        /* logged in this run (the last MAX_MESSAGES are kept) */
} Unit;

struct Driver {
    Unit units[N_UNITS];
};

/* One run (filled by the caller; arrays owned by the caller). */
typedef struct {
    double t0, h, stop_time;
    long long n_steps;
    /* start values per unit */
    int n_real[N_UNITS];
    const unsigned int *real_vr[N_UNITS];
    const double *real_value[N_UNITS];
    int n_integer[N_UNITS];
    const unsigned int *integer_vr[N_UNITS];
    const int *integer_value[N_UNITS];
    int n_boolean[N_UNITS];
    const unsigned int *boolean_vr[N_UNITS];
    const int *boolean_value[N_UNITS];
    /* wiring: plant output plant_x_vr[i] -> controller input ctrl_x_vr[i];
     * controller outputs ctrl_read_vr[0..n_u-1] (u) -> plant inputs plant_u_vr[0..n_u-1] */
    int n_x;
    const unsigned int *plant_x_vr;
    const unsigned int *ctrl_x_vr;
    int n_u;
    const unsigned int *plant_u_vr;
    /* the controller's outputs read at every point (u first), the plant's outputs read
     * after initialization and after every step (its x first) */
    int n_ctrl_read;
    const unsigned int *ctrl_read_vr;
    int n_plant_read;
    const unsigned int *plant_read_vr;
    /* the controller's outputs read at t_N (the metrics) */
    int n_final;
    const unsigned int *final_vr;
    double *final_value;
    /* recording: rows k % every == 0 and the last, each [t, ctrl reads, plant reads];
     * every = 0: none */
    long long every;
    double *record;
    long long record_capacity;   /* rows */
} RunSpec;

typedef struct {
    int status;         /* 0 ok; else the FMI status of the failed call */
    int unit;           /* the failing unit (0 controller, 1 plant), -1 */
    int call;           /* CALL_* */
    double time;        /* the time of the failed call */
    long long rows;     /* communication points exchanged (the master's rows) */
    long long recorded; /* rows written to record */
    double elapsed;     /* s: setup, initialization and stepping (without the reset) */
} RunResult;

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    Unit *u = (Unit *)env;
    Message *m;
    va_list ap;
    (void)instance;
    if (u == NULL) {
        return;
    }
    m = &u->messages[u->n_messages % MAX_MESSAGES];
    u->n_messages++;
    m->status = (int)status;
    snprintf(m->category, sizeof m->category, "%s", category == NULL ? "" : category);
    va_start(ap, message);
    if (message == NULL) {
        m->text[0] = '\0';
    } else {
        vsnprintf(m->text, sizeof m->text, message, ap);
    }
    va_end(ap);
}

static int instantiate(Unit *u)
{
    u->c = u->fn.instantiate(u->name, fmi2CoSimulation, u->guid, u->resources, &u->callbacks,
                          fmi2False, fmi2True);
    u->initialized = 0;
    return u->c != NULL;
}

static void close_unit(Unit *u)
{
    if (u->c != NULL) {
        if (u->initialized) {
            u->fn.terminate(u->c);
        }
        u->fn.free_instance(u->c);
    }
    u->c = NULL;
    fmi_unload(&u->fn.lib);
}

EXPORT void tpsmc_driver_close(Driver *d)
{
    int i;
    if (d == NULL) {
        return;
    }
    for (i = 0; i < N_UNITS; i++) {
        close_unit(&d->units[i]);
    }
    free(d);
}

/* Load and instantiate the two units; NULL with the reason in err. */
EXPORT Driver *tpsmc_driver_open(const char *const *libraries, const char *const *guids,
                                 const char *const *resources, char *err, int errlen)
{
    static const char *const names[N_UNITS] = {"controller", "plant"};
    Driver *d = (Driver *)calloc(1, sizeof(Driver));
    char load_err[1024];
    int i;
    err[0] = '\0';
    if (d == NULL) {
        snprintf(err, (size_t)errlen, "out of memory");
        return NULL;
    }
    for (i = 0; i < N_UNITS; i++) {
        Unit *u = &d->units[i];
        u->driver = d;
        u->index = i;
        snprintf(u->name, sizeof u->name, "%s", names[i]);
        snprintf(u->guid, sizeof u->guid, "%s", guids[i]);
        snprintf(u->resources, sizeof u->resources, "%s", resources[i]);
        if (fmi2_load(&u->fn, libraries[i], 0, load_err, sizeof load_err) != 0) {
            snprintf(err, (size_t)errlen, "%s FMU: %s", u->name, load_err);
            tpsmc_driver_close(d);
            return NULL;
        }
        u->callbacks.logger = logger;
        u->callbacks.allocateMemory = calloc;
        u->callbacks.freeMemory = free;
        u->callbacks.componentEnvironment = u;
        if (!instantiate(u)) {
            snprintf(err, (size_t)errlen, "%s FMU: fmi2Instantiate failed%s%s", u->name,
                     u->n_messages ? ": " : "",
                     u->n_messages ? u->messages[(u->n_messages - 1) % MAX_MESSAGES].text : "");
            tpsmc_driver_close(d);
            return NULL;
        }
    }
    return d;
}

EXPORT long tpsmc_driver_message_count(const Driver *d, int unit)
{
    return d->units[unit].n_messages;
}

/* Message j (0 = the oldest kept) of the last run of unit; 0 if there is none. */
EXPORT int tpsmc_driver_message(const Driver *d, int unit, long j, int *status, char *category,
                                int category_len, char *text, int text_len)
{
    const Unit *u = &d->units[unit];
    long first = u->n_messages > MAX_MESSAGES ? u->n_messages - MAX_MESSAGES : 0;
    const Message *m;
    if (j < 0 || first + j >= u->n_messages) {
        return 0;
    }
    m = &u->messages[(first + j) % MAX_MESSAGES];
    *status = m->status;
    snprintf(category, (size_t)category_len, "%s", m->category);
    snprintf(text, (size_t)text_len, "%s", m->text);
    return 1;
}

#define FAIL(UNIT, CALL, T, S)                                                      \
    do {                                                                            \
        res->status = (int)(S);                                                     \
        res->unit = (UNIT);                                                         \
        res->call = (CALL);                                                         \
        res->time = (T);                                                            \
        goto done;                                                                  \
    } while (0)

static void record_row(const RunSpec *s, RunResult *res, double t, const double *cr,
                       const double *pr)
{
    double *row;
    int j;
    if (res->recorded >= s->record_capacity) {
        return;
    }
    row = s->record + res->recorded * (long long)(1 + s->n_ctrl_read + s->n_plant_read);
    row[0] = t;
    for (j = 0; j < s->n_ctrl_read; j++) {
        row[1 + j] = cr[j];
    }
    for (j = 0; j < s->n_plant_read; j++) {
        row[1 + s->n_ctrl_read + j] = pr[j];
    }
    res->recorded++;
}

/* One closed-loop run; 0 when it reached t_N, else the status of the failed call. */
EXPORT int tpsmc_driver_run(Driver *d, const RunSpec *s, RunResult *res, double *ctrl_values,
                            double *plant_values)
{
    Unit *ctrl = &d->units[0], *plant = &d->units[1];
    double *cr = ctrl_values, *pr = plant_values, t = s->t0, started = now();
    fmi2Status st;
    long long k;
    int i, j;
    memset(res, 0, sizeof *res);
    res->unit = -1;
    for (i = 0; i < N_UNITS; i++) {
        Unit *u = &d->units[i];
        if (u->c == NULL) {  /* after a fatal error: a new instance */
            u->n_messages = 0;
            if (!instantiate(u)) {
                FAIL(i, CALL_INSTANTIATE, s->t0, fmi2Fatal);
            }
        }
        if (u->initialized) {
            u->fn.terminate(u->c);
            u->initialized = 0;
        }
        st = u->fn.reset(u->c);
        if (st > fmi2Warning) {
            FAIL(i, CALL_RESET, s->t0, st);
        }
        u->n_messages = 0;
    }
    started = now();
    for (i = 0; i < N_UNITS; i++) {
        Unit *u = &d->units[i];
        st = u->fn.setup(u->c, fmi2False, 0.0, s->t0, fmi2True, s->stop_time);
        if (st > fmi2Warning) {
            FAIL(i, CALL_SETUP, s->t0, st);
        }
        if (s->n_real[i] > 0) {
            st = u->fn.set_real(u->c, s->real_vr[i], (size_t)s->n_real[i], s->real_value[i]);
            if (st > fmi2Warning) {
                FAIL(i, CALL_SET_REAL, s->t0, st);
            }
        }
        if (s->n_integer[i] > 0) {
            st = u->fn.set_integer(u->c, s->integer_vr[i], (size_t)s->n_integer[i],
                                s->integer_value[i]);
            if (st > fmi2Warning) {
                FAIL(i, CALL_SET_INTEGER, s->t0, st);
            }
        }
        if (s->n_boolean[i] > 0) {
            st = u->fn.set_boolean(u->c, s->boolean_vr[i], (size_t)s->n_boolean[i],
                                s->boolean_value[i]);
            if (st > fmi2Warning) {
                FAIL(i, CALL_SET_BOOLEAN, s->t0, st);
            }
        }
        st = u->fn.enter_init(u->c);
        if (st > fmi2Warning) {
            FAIL(i, CALL_ENTER_INIT, s->t0, st);
        }
        u->initialized = 1;
    }
    for (i = 0; i < N_UNITS; i++) {
        Unit *u = &d->units[i];
        st = u->fn.exit_init(u->c);
        if (st > fmi2Warning) {
            FAIL(i, CALL_EXIT_INIT, s->t0, st);
        }
    }
    st = plant->fn.get_real(plant->c, s->plant_read_vr, (size_t)s->n_plant_read, pr);
    if (st > fmi2Warning) {
        FAIL(1, CALL_GET_REAL, s->t0, st);
    }
    for (k = 0; k <= s->n_steps; k++) {
        t = s->t0 + (double)k * s->h;
        st = ctrl->fn.set_real(ctrl->c, s->ctrl_x_vr, (size_t)s->n_x, pr);
        if (st > fmi2Warning) {
            FAIL(0, CALL_SET_REAL, t, st);
        }
        st = ctrl->fn.get_real(ctrl->c, s->ctrl_read_vr, (size_t)s->n_ctrl_read, cr);
        if (st > fmi2Warning) {
            FAIL(0, CALL_GET_REAL, t, st);
        }
        st = plant->fn.set_real(plant->c, s->plant_u_vr, (size_t)s->n_u, cr);
        if (st > fmi2Warning) {
            FAIL(1, CALL_SET_REAL, t, st);
        }
        res->rows = k + 1;
        if (s->every > 0 && (k % s->every == 0 || k == s->n_steps)) {
            record_row(s, res, t, cr, pr);
        }
        if (k == s->n_steps) {
            break;
        }
        st = ctrl->fn.do_step(ctrl->c, t, s->h, fmi2True);
        if (st > fmi2Warning) {
            FAIL(0, CALL_DO_STEP, t, st);
        }
        st = plant->fn.do_step(plant->c, t, s->h, fmi2True);
        if (st > fmi2Warning) {
            FAIL(1, CALL_DO_STEP, t, st);
        }
        st = plant->fn.get_real(plant->c, s->plant_read_vr, (size_t)s->n_plant_read, pr);
        if (st > fmi2Warning) {
            FAIL(1, CALL_GET_REAL, t + s->h, st);
        }
    }
    if (s->n_final > 0) {
        st = ctrl->fn.get_real(ctrl->c, s->final_vr, (size_t)s->n_final, s->final_value);
        if (st > fmi2Warning) {
            FAIL(0, CALL_GET_REAL, t, st);
        }
    }
done:
    for (j = 0; j < N_UNITS; j++) {
        Unit *u = &d->units[j];
        if (u->c != NULL && u->initialized) {
            u->fn.terminate(u->c);
            u->initialized = 0;
        }
        if (res->status >= fmi2Fatal && res->unit == j && u->c != NULL) {
            u->fn.free_instance(u->c);  /* a fatal error: instantiated again next run */
            u->c = NULL;
        }
    }
    res->elapsed = now() - started;
    return res->status;
}

/* A block of n runs: run r takes the start values of row r of the per-unit matrices
 * real_values[u] (n x base->n_real[u]), integer_values[u], boolean_values[u] (the value
 * references are base's), writes its result to results[r], its final values to row r
 * of final_values (n x base->n_final) and its wall time (reset to the end) to wall[r].
 * It stops after the first run that fails (whose messages the caller then reads):
 * the number of runs done. */
EXPORT long long tpsmc_driver_run_block(Driver *d, const RunSpec *base, long long n,
                                        const double *const *real_values,
                                        const int *const *integer_values,
                                        const int *const *boolean_values, RunResult *results,
                                        double *final_values, double *wall,
                                        double *ctrl_values, double *plant_values)
{
    RunSpec s = *base;
    long long r;
    int u;
    for (r = 0; r < n; r++) {
        double started = now();
        for (u = 0; u < N_UNITS; u++) {
            s.real_value[u] = real_values[u] + r * base->n_real[u];
            s.integer_value[u] = integer_values[u] + r * base->n_integer[u];
            s.boolean_value[u] = boolean_values[u] + r * base->n_boolean[u];
        }
        s.final_value = final_values + r * base->n_final;
        tpsmc_driver_run(d, &s, &results[r], ctrl_values, plant_values);
        wall[r] = now() - started;
        if (results[r].status != 0) {
            return r + 1;
        }
    }
    return n;
}
