/* A minimal FMI 3.0 Co-Simulation host with no Python, the sibling of host.c
 * (FMI 2.0) with the same configuration format and output.  It loads the
 * shared libraries of FMUs (extracted beforehand; dlopen, or LoadLibrary on
 * Windows, so that it also runs cross-compiled under wine), drives them
 * through the FMI 3.0 functions (the function table of tpsmc/native/fmi_host.h)
 * and prints the recorded outputs as CSV.  On Linux it lists the shared objects
 * it loaded on stderr, as host.c does.
 *
 * Usage: host3 CONFIG
 *
 * CONFIG, one directive per line ('#' starts a comment):
 *
 *   fmu NAME LIBRARY TOKEN               load and instantiate an FMU
 *   array NAME VR N                      the Float64 variable VR of NAME is an
 *                                        array of N elements (default: scalar)
 *   set NAME float64|int32 VR[:I] VALUE  a start value (element I of an array)
 *   connect FROM VR[:I] TO VR[:J]        element I of a Float64 output of FROM
 *                                        feeds element J of an input of TO
 *   order NAME NAME ...                  Gauss-Seidel order (default: file order)
 *   record NAME VR[:I] COLUMN            a Float64 (element) to print
 *   run START STEP N                     N communication steps of size STEP
 *   checkpoint K                         save (serialized) every FMU's state at
 *                                        step K; replay from K, same rows required
 *   reset                                fmi3Reset, run again, same rows required
 *
 * Arrays are read and written whole (FMI 3.0 has no element access): an
 * element is set by reading the array, changing it and writing it back.
 *
 * Exit status: 0 on success, 1 on an FMI error, 2 on a bad configuration,
 * 3 when a replay differs.
 */
#ifdef __linux__
#define _GNU_SOURCE /* dl_iterate_phdr */
#include <link.h>
#endif
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmi_host.h"

#define MAX_FMUS 8
#define MAX_ITEMS 256
#define MAX_ARRAY 64

typedef struct {
    char name[64];
    Fmi3Functions fn;
    fmi3Instance c;
    fmi3Byte *saved;
    size_t saved_size;
    unsigned int array_vr[MAX_ITEMS];
    size_t array_n[MAX_ITEMS];
    int n_arrays;
} Fmu;

typedef struct { int fmu; unsigned int vr; size_t index; } Ref;
typedef struct { Ref from, to; } Link;
typedef struct { Ref ref; char type; double value; } StartValue;
typedef struct { Ref ref; char column[64]; } Record;

static Fmu fmus[MAX_FMUS];
static int n_fmus;
static Link links[MAX_ITEMS];
static int n_links;
static StartValue sets[MAX_ITEMS];
static int n_sets;
static Record records[MAX_ITEMS];
static int n_records;
static int order[MAX_FMUS];
static int n_order;
static double start_time, step_size;
static long n_steps = -1;
static long checkpoint_at = -1;
static int do_reset_replay;

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                   fmi3String message)
{
    fprintf(stderr, "[%s] %s (status %d): %s\n", (const char *)env, category, (int)status,
            message);
}

static int find_fmu(const char *name)
{
    int i;
    for (i = 0; i < n_fmus; i++) {
        if (strcmp(fmus[i].name, name) == 0) {
            return i;
        }
    }
    fprintf(stderr, "unknown FMU %s\n", name);
    exit(2);
}

static void load(const char *name, const char *library, const char *token)
{
    Fmu *f;
    char err[1024];
    if (n_fmus == MAX_FMUS) {
        fprintf(stderr, "too many FMUs\n");
        exit(2);
    }
    f = &fmus[n_fmus];
    {
        size_t len = strlen(name) < sizeof f->name ? strlen(name) : sizeof f->name - 1;
        memcpy(f->name, name, len);
        f->name[len] = '\0';
    }
    if (fmi3_load(&f->fn, library, 1, err, sizeof err) != 0) {
        fprintf(stderr, "%s: %s\n", name, err);
        exit(2);
    }
    f->c = f->fn.instantiate(name, token, NULL, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0,
                          (fmi3InstanceEnvironment)f->name, logger, NULL);
    if (f->c == NULL) {
        fprintf(stderr, "%s: fmi3InstantiateCoSimulation failed\n", name);
        exit(1);
    }
    order[n_fmus] = n_fmus;
    n_fmus++;
}

static void check(const Fmu *f, const char *call, fmi3Status status, double t)
{
    if (status > fmi3Warning) {
        fflush(stdout);
        fprintf(stderr, "%s: %s failed with status %d at t = %.17g s\n", f->name, call,
                (int)status, t);
        exit(1);
    }
}

static size_t size_of(const Fmu *f, unsigned int vr)
{
    int a;
    for (a = 0; a < f->n_arrays; a++) {
        if (f->array_vr[a] == vr) {
            return f->array_n[a];
        }
    }
    return 1;
}

/* "VR" or "VR:I" */
static Ref ref(int fmu, const char *text)
{
    Ref r;
    r.fmu = fmu;
    r.index = 0;
    if (sscanf(text, "%u:%zu", &r.vr, &r.index) < 1 || r.index >= size_of(&fmus[fmu], r.vr)) {
        fprintf(stderr, "bad value reference %s\n", text);
        exit(2);
    }
    return r;
}

static double get(Ref r, double t)
{
    Fmu *f = &fmus[r.fmu];
    double v[MAX_ARRAY];
    size_t n = size_of(f, r.vr);
    check(f, "fmi3GetFloat64", f->fn.get_float64(f->c, &r.vr, 1, v, n), t);
    return v[r.index];
}

static void set(Ref r, double value, double t, int read_first)
{
    Fmu *f = &fmus[r.fmu];
    double v[MAX_ARRAY];
    size_t n = size_of(f, r.vr);
    if (n > 1 && read_first) {
        check(f, "fmi3GetFloat64", f->fn.get_float64(f->c, &r.vr, 1, v, n), t);
    }
    v[r.index] = value;
    check(f, "fmi3SetFloat64", f->fn.set_float64(f->c, &r.vr, 1, v, n), t);
}

static void parse(const char *path)
{
    char line[1024];
    int lineno = 0, order_given = 0;
    FILE *in = fopen(path, "r");
    if (in == NULL) {
        fprintf(stderr, "cannot open %s\n", path);
        exit(2);
    }
    while (fgets(line, sizeof line, in) != NULL) {
        char a[512], b[512], c[512], d[512], e[512];
        unsigned int vr;
        size_t n;
        double value;
        char *hash = strchr(line, '#');
        lineno++;
        if (hash != NULL) {
            *hash = '\0';
        }
        if (sscanf(line, "%511s", a) != 1) {
            continue;
        }
        if (strcmp(a, "fmu") == 0 && sscanf(line, "%*s %511s %511s %511s", b, c, d) == 3) {
            load(b, c, d);
        } else if (strcmp(a, "array") == 0 && sscanf(line, "%*s %511s %u %zu", b, &vr, &n) == 3 &&
                   n <= MAX_ARRAY) {
            Fmu *f = &fmus[find_fmu(b)];
            f->array_vr[f->n_arrays] = vr;
            f->array_n[f->n_arrays++] = n;
        } else if (strcmp(a, "set") == 0 && n_sets < MAX_ITEMS &&
                   sscanf(line, "%*s %511s %511s %511s %lf", b, c, d, &value) == 4) {
            sets[n_sets].ref = ref(find_fmu(b), d);
            sets[n_sets].type = c[0];
            sets[n_sets].value = value;
            if (strcmp(c, "float64") != 0 && strcmp(c, "int32") != 0) {
                fprintf(stderr, "%s:%d: type must be float64 or int32\n", path, lineno);
                exit(2);
            }
            n_sets++;
        } else if (strcmp(a, "connect") == 0 && n_links < MAX_ITEMS &&
                   sscanf(line, "%*s %511s %511s %511s %511s", b, c, d, e) == 4) {
            links[n_links].from = ref(find_fmu(b), c);
            links[n_links].to = ref(find_fmu(d), e);
            n_links++;
        } else if (strcmp(a, "order") == 0) {
            char *tok = strtok(line, " \t\r\n");
            n_order = 0;
            while ((tok = strtok(NULL, " \t\r\n")) != NULL && n_order < MAX_FMUS) {
                order[n_order++] = find_fmu(tok);
            }
            order_given = 1;
        } else if (strcmp(a, "record") == 0 && n_records < MAX_ITEMS &&
                   sscanf(line, "%*s %511s %511s %63s", b, c, records[n_records].column) == 3) {
            records[n_records].ref = ref(find_fmu(b), c);
            n_records++;
        } else if (strcmp(a, "run") == 0 &&
                   sscanf(line, "%*s %lf %lf %ld", &start_time, &step_size, &n_steps) == 3) {
            /* parsed */
        } else if (strcmp(a, "checkpoint") == 0 && sscanf(line, "%*s %ld", &checkpoint_at) == 1) {
            /* parsed */
        } else if (strcmp(a, "reset") == 0) {
            do_reset_replay = 1;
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
        check(f, "fmi3EnterInitializationMode",
              f->fn.enter_init(f->c, fmi3False, 0.0, start_time, fmi3False, 0.0), start_time);
        for (s = 0; s < n_sets; s++) {
            if (sets[s].ref.fmu != i) {
                continue;
            }
            if (sets[s].type == 'f') {
                set(sets[s].ref, sets[s].value, start_time, 1);
            } else {
                fmi3Int32 v = (fmi3Int32)sets[s].value;
                check(f, "fmi3SetInt32", f->fn.set_int32(f->c, &sets[s].ref.vr, 1, &v, 1), start_time);
            }
        }
    }
    for (i = 0; i < n_fmus; i++) {
        check(&fmus[i], "fmi3ExitInitializationMode", fmus[i].fn.exit_init(fmus[i].c), start_time);
    }
}

static void propagate(double t)
{
    int o, l;
    for (o = 0; o < n_order; o++) {
        for (l = 0; l < n_links; l++) {
            if (links[l].to.fmu == order[o]) {
                set(links[l].to, get(links[l].from, t), t, 1);
            }
        }
    }
}

static void save_states(double t)
{
    int i;
    for (i = 0; i < n_fmus; i++) {
        Fmu *f = &fmus[i];
        fmi3FMUState st = NULL;
        check(f, "fmi3GetFMUState", f->fn.get_state(f->c, &st), t);
        check(f, "fmi3SerializedFMUStateSize", f->fn.state_size(f->c, st, &f->saved_size), t);
        free(f->saved);
        f->saved = (fmi3Byte *)malloc(f->saved_size);
        check(f, "fmi3SerializeFMUState", f->fn.serialize(f->c, st, f->saved, f->saved_size), t);
        check(f, "fmi3FreeFMUState", f->fn.free_state(f->c, &st), t);
    }
}

static void restore_states(double t)
{
    int i;
    for (i = 0; i < n_fmus; i++) {
        Fmu *f = &fmus[i];
        fmi3FMUState st = NULL;
        check(f, "fmi3DeserializeFMUState", f->fn.deserialize(f->c, f->saved, f->saved_size, &st), t);
        check(f, "fmi3SetFMUState", f->fn.set_state(f->c, st), t);
        check(f, "fmi3FreeFMUState", f->fn.free_state(f->c, &st), t);
    }
}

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
        row[0] = t;
        for (i = 0; i < n_records; i++) {
            row[1 + i] = get(records[i].ref, t);
        }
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
            fmi3Boolean event = fmi3True, terminate = fmi3True, early = fmi3True;
            fmi3Float64 last = -1.0;
            check(&fmus[i], "fmi3DoStep", fmus[i].fn.do_step(fmus[i].c, t, step_size, fmi3True,
                                                           &event, &terminate, &early, &last), t);
            if (event || terminate || early) {
                fprintf(stderr, "%s: fmi3DoStep at t = %.17g s set a flag (event %d, terminate %d, "
                        "early return %d)\n", fmus[i].name, t, event, terminate, early);
                exit(1);
            }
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

#ifdef __linux__
static int list_object(struct dl_phdr_info *info, size_t size, void *data)
{
    (void)size;
    (void)data;
    if (info->dlpi_name != NULL && info->dlpi_name[0] != '\0') {
        fprintf(stderr, "loaded: %s\n", info->dlpi_name);
    }
    return 0;
}
#endif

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
    run(0, table, width, 1);
    fflush(stdout);
    if (checkpoint_at >= 0 && checkpoint_at <= n_steps) {
        restore_states(start_time + (double)checkpoint_at * step_size);
        run(checkpoint_at, again, width, 0);
        ok &= compare(table, again, checkpoint_at, width, "checkpoint replay");
    }
    if (do_reset_replay) {
        for (i = 0; i < n_fmus; i++) {
            check(&fmus[i], "fmi3Reset", fmus[i].fn.reset(fmus[i].c), start_time);
        }
        initialize();
        run(0, again, width, 0);
        ok &= compare(table, again, 0, width, "reset replay");
    }
#ifdef __linux__
    dl_iterate_phdr(list_object, NULL);
#endif
    for (i = 0; i < n_fmus; i++) {
        check(&fmus[i], "fmi3Terminate", fmus[i].fn.terminate(fmus[i].c), start_time);
        fmus[i].fn.free_instance(fmus[i].c);
        free(fmus[i].saved);
        fmi_unload(&fmus[i].fn.lib);
    }
    free(table);
    free(again);
    return ok ? 0 : 3;
}
