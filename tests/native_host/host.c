/* A minimal FMI 2.0 Co-Simulation host with no Python: it dlopens the shared
 * libraries of FMUs (extracted beforehand), drives them through the FMI 2.0
 * functions (the function table of tpsmc/native/fmi_host.h) and prints the
 * recorded outputs as CSV on stdout.
 *
 * Usage: host CONFIG
 *
 * CONFIG is a text file, one directive per line ('#' starts a comment):
 *
 *   fmu NAME LIBRARY GUID RESOURCE_URI   load and instantiate an FMU
 *   set NAME real|integer|boolean VR VALUE
 *                                        a start value (before initialization)
 *   connect FROM VR TO VR                a Real output of FROM feeds a Real
 *                                        input of TO
 *   harmonic TO VR OFFSET SIN COS OMEGA  the Real input VR of TO is
 *                                        OFFSET + SIN sin(OMEGA t) + COS cos(OMEGA t)
 *   order NAME NAME ...                  the order in which the FMUs' inputs are
 *                                        updated at each communication point
 *                                        (Gauss-Seidel); default: file order
 *   record NAME VR COLUMN                a Real variable to print
 *   run START STEP N                     N communication steps of size STEP
 *   checkpoint K                         save every FMU's state (serialized) at
 *                                        step K; after the run restore it, run
 *                                        from step K again and require the same
 *                                        rows bit for bit
 *   reset                                after the run, fmi2Reset every FMU, run
 *                                        again and require the same rows bit for bit
 *   quiet                                record but do not print the rows (timing)
 *
 * At t_k = START + k STEP the host, for each FMU in 'order', sets the FMU's
 * inputs (connections: fmi2GetReal of the source, then fmi2SetReal; harmonic
 * inputs), then records one row, then calls fmi2DoStep(t_k, STEP) on every
 * FMU (k < N).  The last row is t_N, without a step.
 *
 * After the run the host lists every shared object mapped into its process on
 * stderr ("loaded: PATH"), so a caller can check that no Python runtime was
 * involved.
 *
 * Exit status: 0 on success, 1 on an FMI error (its status and the FMU's
 * logged messages are printed on stderr; the rows before it are printed),
 * 2 on a bad configuration, 3 when a checkpoint or reset replay differs.
 */
#define _GNU_SOURCE /* dl_iterate_phdr */
#include <link.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi_host.h"

#define MAX_FMUS 8
#define MAX_LINKS 64
#define MAX_RECORDS 64
#define MAX_SETS 256

typedef struct {
    char name[64];
    Fmi2Functions fn;
    fmi2Component c;
    fmi2Byte *saved;
    size_t saved_size;
} Fmu;

typedef struct {
    int from, to; /* from < 0: harmonic */
    fmi2ValueReference from_vr, to_vr;
    double offset, sin_c, cos_c, omega;
} Link;

typedef struct {
    int fmu;
    char type; /* 'r', 'i', 'b' */
    fmi2ValueReference vr;
    double value;
} StartValue;

typedef struct {
    int fmu;
    fmi2ValueReference vr;
    char column[64];
} Record;

static Fmu fmus[MAX_FMUS];
static int n_fmus;
static Link links[MAX_LINKS];
static int n_links;
static StartValue sets[MAX_SETS];
static int n_sets;
static Record records[MAX_RECORDS];
static int n_records;
static int order[MAX_FMUS];
static int n_order;
static double start_time, step_size;
static long n_steps = -1;
static long checkpoint_at = -1;
static int do_reset_replay;
static int quiet;

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s] %s (status %d): ", instance, category, (int)status);
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static int find_fmu(const char *name)
{
    int i;
    for (i = 0; i < n_fmus; i++) {
        if (strcmp(fmus[i].name, name) == 0) {
            return i;
        }
    }
    fprintf(stderr, "config: unknown FMU '%s'\n", name);
    exit(2);
}

static void load(const char *name, const char *library, const char *guid, const char *uri)
{
    Fmu *f;
    char err[1024];
    if (n_fmus == MAX_FMUS) {
        fprintf(stderr, "config: too many FMUs\n");
        exit(2);
    }
    f = &fmus[n_fmus];
    if (strlen(name) >= sizeof f->name) {
        fprintf(stderr, "config: FMU name too long: %s\n", name);
        exit(2);
    }
    memcpy(f->name, name, strlen(name) + 1);
    if (fmi2_load(&f->fn, library, 1, err, sizeof err) != 0) {
        fprintf(stderr, "%s: %s\n", name, err);
        exit(2);
    }
    f->c = f->fn.instantiate(name, fmi2CoSimulation, guid, uri, &callbacks, fmi2False, fmi2False);
    if (f->c == NULL) {
        fprintf(stderr, "%s: fmi2Instantiate failed\n", name);
        exit(1);
    }
    order[n_fmus] = n_fmus;
    n_fmus++;
}

static void check(const Fmu *f, const char *call, fmi2Status status, double t)
{
    if (status > fmi2Warning) {
        fflush(stdout);
        fprintf(stderr, "%s: %s failed with status %d at t = %.17g s\n", f->name, call,
                (int)status, t);
        exit(1);
    }
}

static void parse(const char *path)
{
    char line[1024];
    int lineno = 0;
    int order_given = 0;
    FILE *in = fopen(path, "r");
    if (in == NULL) {
        fprintf(stderr, "cannot open %s\n", path);
        exit(2);
    }
    while (fgets(line, sizeof line, in) != NULL) {
        char a[512], b[512], c[512], d[512], e[512];
        char *hash = strchr(line, '#');
        lineno++;
        if (hash != NULL) {
            *hash = '\0';
        }
        if (sscanf(line, "%511s", a) != 1) {
            continue;
        }
        if (strcmp(a, "fmu") == 0 && sscanf(line, "%*s %511s %511s %511s %511s", b, c, d, e) == 4) {
            load(b, c, d, e);
        } else if (strcmp(a, "set") == 0 && n_sets < MAX_SETS &&
                   sscanf(line, "%*s %511s %511s %u %lf", b, c, &sets[n_sets].vr,
                          &sets[n_sets].value) == 4) {
            sets[n_sets].fmu = find_fmu(b);
            sets[n_sets].type = c[0];
            if (strcmp(c, "real") != 0 && strcmp(c, "integer") != 0 && strcmp(c, "boolean") != 0) {
                fprintf(stderr, "%s:%d: type must be real, integer or boolean\n", path, lineno);
                exit(2);
            }
            n_sets++;
        } else if (strcmp(a, "connect") == 0 && n_links < MAX_LINKS &&
                   sscanf(line, "%*s %511s %u %511s %u", b, &links[n_links].from_vr, c,
                          &links[n_links].to_vr) == 4) {
            links[n_links].from = find_fmu(b);
            links[n_links].to = find_fmu(c);
            n_links++;
        } else if (strcmp(a, "harmonic") == 0 && n_links < MAX_LINKS &&
                   sscanf(line, "%*s %511s %u %lf %lf %lf %lf", b, &links[n_links].to_vr,
                          &links[n_links].offset, &links[n_links].sin_c, &links[n_links].cos_c,
                          &links[n_links].omega) == 6) {
            links[n_links].from = -1;
            links[n_links].to = find_fmu(b);
            n_links++;
        } else if (strcmp(a, "order") == 0) {
            char *tok = strtok(line, " \t\r\n");
            n_order = 0;
            while ((tok = strtok(NULL, " \t\r\n")) != NULL && n_order < MAX_FMUS) {
                order[n_order++] = find_fmu(tok);
            }
            order_given = 1;
        } else if (strcmp(a, "record") == 0 && n_records < MAX_RECORDS &&
                   sscanf(line, "%*s %511s %u %63s", b, &records[n_records].vr,
                          records[n_records].column) == 3) {
            records[n_records].fmu = find_fmu(b);
            n_records++;
        } else if (strcmp(a, "run") == 0 &&
                   sscanf(line, "%*s %lf %lf %ld", &start_time, &step_size, &n_steps) == 3) {
            /* parsed */
        } else if (strcmp(a, "checkpoint") == 0 && sscanf(line, "%*s %ld", &checkpoint_at) == 1) {
            /* parsed */
        } else if (strcmp(a, "reset") == 0) {
            do_reset_replay = 1;
        } else if (strcmp(a, "quiet") == 0) {
            quiet = 1;
        } else {
            fprintf(stderr, "%s:%d: cannot parse: %s", path, lineno, line);
            exit(2);
        }
    }
    fclose(in);
    if (!order_given) {
        n_order = n_fmus;
    }
    if (n_steps < 0 || !(step_size > 0.0)) {
        fprintf(stderr, "%s: a 'run START STEP N' line with STEP > 0 is required\n", path);
        exit(2);
    }
}

static void initialize(void)
{
    int i, s;
    for (i = 0; i < n_fmus; i++) {
        Fmu *f = &fmus[i];
        check(f, "fmi2SetupExperiment", f->fn.setup(f->c, fmi2False, 0.0, start_time, fmi2False, 0.0),
              start_time);
        for (s = 0; s < n_sets; s++) {
            if (sets[s].fmu != i) {
                continue;
            }
            if (sets[s].type == 'r') {
                check(f, "fmi2SetReal", f->fn.set_real(f->c, &sets[s].vr, 1, &sets[s].value),
                      start_time);
            } else if (sets[s].type == 'i') {
                fmi2Integer v = (fmi2Integer)sets[s].value;
                check(f, "fmi2SetInteger", f->fn.set_integer(f->c, &sets[s].vr, 1, &v), start_time);
            } else {
                fmi2Boolean v = sets[s].value != 0.0;
                check(f, "fmi2SetBoolean", f->fn.set_boolean(f->c, &sets[s].vr, 1, &v), start_time);
            }
        }
        check(f, "fmi2EnterInitializationMode", f->fn.enter_init(f->c), start_time);
    }
    for (i = 0; i < n_fmus; i++) {
        check(&fmus[i], "fmi2ExitInitializationMode", fmus[i].fn.exit_init(fmus[i].c), start_time);
    }
}

/* Set every input of every FMU (in 'order') for time t. */
static void propagate(double t)
{
    int o, l;
    for (o = 0; o < n_order; o++) {
        int i = order[o];
        for (l = 0; l < n_links; l++) {
            Link *k = &links[l];
            double v;
            if (k->to != i) {
                continue;
            }
            if (k->from < 0) {
                v = k->offset + k->sin_c * sin(k->omega * t) + k->cos_c * cos(k->omega * t);
            } else {
                Fmu *src = &fmus[k->from];
                check(src, "fmi2GetReal", src->fn.get_real(src->c, &k->from_vr, 1, &v), t);
            }
            check(&fmus[i], "fmi2SetReal", fmus[i].fn.set_real(fmus[i].c, &k->to_vr, 1, &v), t);
        }
    }
}

static void record_row(double t, double *row)
{
    int r;
    row[0] = t;
    for (r = 0; r < n_records; r++) {
        Fmu *f = &fmus[records[r].fmu];
        check(f, "fmi2GetReal", f->fn.get_real(f->c, &records[r].vr, 1, &row[1 + r]), t);
    }
}

static void save_states(double t)
{
    int i;
    for (i = 0; i < n_fmus; i++) {
        Fmu *f = &fmus[i];
        fmi2FMUstate st = NULL;
        check(f, "fmi2GetFMUstate", f->fn.get_state(f->c, &st), t);
        check(f, "fmi2SerializedFMUstateSize", f->fn.state_size(f->c, st, &f->saved_size), t);
        free(f->saved);
        f->saved = (fmi2Byte *)malloc(f->saved_size);
        check(f, "fmi2SerializeFMUstate", f->fn.serialize(f->c, st, f->saved, f->saved_size), t);
        check(f, "fmi2FreeFMUstate", f->fn.free_state(f->c, &st), t);
    }
}

static void restore_states(double t)
{
    int i;
    for (i = 0; i < n_fmus; i++) {
        Fmu *f = &fmus[i];
        fmi2FMUstate st = NULL;
        check(f, "fmi2DeSerializeFMUstate", f->fn.deserialize(f->c, f->saved, f->saved_size, &st), t);
        check(f, "fmi2SetFMUstate", f->fn.set_state(f->c, st), t);
        check(f, "fmi2FreeFMUstate", f->fn.free_state(f->c, &st), t);
    }
}

/* Run steps first..n_steps, writing rows into table (row k at k * width). */
static void run(long first, double *table, int width, int print)
{
    long k;
    int i;
    for (k = first; k <= n_steps; k++) {
        double t = start_time + (double)k * step_size;
        double *row = table + (size_t)k * (size_t)width;
        if (k == checkpoint_at && first == 0) {
            save_states(t);
        }
        propagate(t);
        record_row(t, row);
        if (print) {
            for (i = 0; i < width; i++) {
                printf(i == 0 ? "%.17g" : ",%.17g", row[i]);
            }
            putchar('\n');
        }
        if (k == n_steps) {
            break;
        }
        for (i = 0; i < n_fmus; i++) {
            check(&fmus[i], "fmi2DoStep", fmus[i].fn.do_step(fmus[i].c, t, step_size, fmi2True), t);
        }
    }
}

static int compare(const double *a, const double *b, long first, int width, const char *what)
{
    long k;
    int i;
    for (k = first; k <= n_steps; k++) {
        for (i = 0; i < width; i++) {
            double x = a[(size_t)k * (size_t)width + (size_t)i];
            double y = b[(size_t)k * (size_t)width + (size_t)i];
            if (memcmp(&x, &y, sizeof x) != 0) {
                fprintf(stderr, "%s: row %ld column %d differs: %.17g vs %.17g\n", what, k, i, x, y);
                return 0;
            }
        }
    }
    fprintf(stderr, "%s: rows %ld..%ld identical\n", what, first, n_steps);
    return 1;
}

static int list_object(struct dl_phdr_info *info, size_t size, void *data)
{
    (void)size;
    (void)data;
    if (info->dlpi_name != NULL && info->dlpi_name[0] != '\0') {
        fprintf(stderr, "loaded: %s\n", info->dlpi_name);
    }
    return 0;
}

int main(int argc, char **argv)
{
    int i, width, ok = 1;
    double *table, *again;
    if (argc != 2) {
        fprintf(stderr, "usage: %s CONFIG\n", argv[0]);
        return 2;
    }
    parse(argv[1]);
    width = 1 + n_records;
    table = (double *)calloc((size_t)(n_steps + 1) * (size_t)width, sizeof(double));
    again = (double *)calloc((size_t)(n_steps + 1) * (size_t)width, sizeof(double));
    if (table == NULL || again == NULL) {
        fprintf(stderr, "out of memory\n");
        return 2;
    }
    printf("\"time\"");
    for (i = 0; i < n_records; i++) {
        printf(",\"%s\"", records[i].column);
    }
    putchar('\n');
    initialize();
    run(0, table, width, !quiet);
    fflush(stdout);
    if (checkpoint_at >= 0 && checkpoint_at <= n_steps) {
        restore_states(start_time + (double)checkpoint_at * step_size);
        run(checkpoint_at, again, width, 0);
        ok &= compare(table, again, checkpoint_at, width, "checkpoint replay");
    }
    if (do_reset_replay) {
        for (i = 0; i < n_fmus; i++) {
            check(&fmus[i], "fmi2Reset", fmus[i].fn.reset(fmus[i].c), start_time);
        }
        initialize();
        run(0, again, width, 0);
        ok &= compare(table, again, 0, width, "reset replay");
    }
    dl_iterate_phdr(list_object, NULL);
    for (i = 0; i < n_fmus; i++) {
        check(&fmus[i], "fmi2Terminate", fmus[i].fn.terminate(fmus[i].c), start_time);
        fmus[i].fn.free_instance(fmus[i].c);
        free(fmus[i].saved);
        fmi_unload(&fmus[i].fn.lib);
    }
    free(table);
    free(again);
    return ok ? 0 : 3;
}
