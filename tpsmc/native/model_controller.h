/* Controller model of the tpsmc native FMUs: TP-PDC equivalent control plus
 * adaptive (integral) sliding-mode control, as tpsmc.runtime.control.AdaptiveSMC.
 *
 * Included by the generated model_config.h after the sizes (N_STATES, N_INPUTS,
 * N_VERTICES, N_PARAMS, TP_U_SIZE) and the variable indices (CTRL_*).  The quantities of
 * the input channels are arrays of N_INPUTS (with one input each holds the index of the
 * scalar variable: u, sigma, k0, ...).
 */
#ifndef TPSMC_MODEL_CONTROLLER_H
#define TPSMC_MODEL_CONTROLLER_H

/* Per scheduling parameter k: the TP weighting functions sampled on a
 * uniform grid; exactly the numbers tpsmc.design.tp.TPModel interpolates with. */
typedef struct {
    double lo, hi;   /* domain */
    double tol;      /* ends: |p - end| <= tol is clamped, beyond is an error */
    double inv;      /* (grid - 1) / (hi - lo) */
    int gm1;         /* grid - 1 */
    int n_weights;   /* I_k */
    int offset;      /* row 0 of U_k in TP_U (row-major, grid x I_k) */
} TPParameter;

/* Baked design data (generated model_data.c). */
extern const TPParameter TP_PARAMETERS[N_PARAMS];
extern const double TP_U[TP_U_SIZE];
extern const double TP_A[N_VERTICES][N_STATES * N_STATES];
extern const double TP_B[N_VERTICES][N_STATES * N_INPUTS];   /* entry (l, j) at l m + j */
extern const char *const TP_PARAMETER_NAME[N_PARAMS];   /* the scheduling variables */

/* The scheduling variables p = p(x) of the plant (nominal parameters), generated from
 * its plant file in the operation order of the Python code. */
void tp_scheduling(const double *x, double *p);

/* Indices of the controller's vector variables among the Reals. */
extern const short CTRL_X[N_STATES];
extern const short CTRL_XD[N_STATES];
extern const short CTRL_C[N_INPUTS * N_STATES];               /* C (i, j) at i n + j */
extern const short CTRL_K[N_VERTICES * N_INPUTS * N_STATES];  /* K_v (i, j): (v m + i) n + j */
extern const short CTRL_REF_OFFSET[N_STATES];
extern const short CTRL_REF_SIN[N_STATES];
extern const short CTRL_REF_COS[N_STATES];
/* per input channel */
extern const short CTRL_U[N_INPUTS];
extern const short CTRL_U_EQ[N_INPUTS];
extern const short CTRL_U_AS[N_INPUTS];
extern const short CTRL_SIGMA[N_INPUTS];
extern const short CTRL_K_OUT[N_INPUTS];
extern const short CTRL_K0[N_INPUTS];
extern const short CTRL_KBAR[N_INPUTS];
extern const short CTRL_PSI[N_INPUTS];
extern const short CTRL_EPS[N_INPUTS];
extern const short CTRL_MU[N_INPUTS];
#if N_INPUTS > 1
extern const short CTRL_OUT_MAX_ABS_U_CHANNEL[N_INPUTS];
extern const short CTRL_OUT_MAX_ABS_SIGMA_CHANNEL[N_INPUTS];
extern const short CTRL_OUT_TV_U_CHANNEL[N_INPUTS];
extern const short CTRL_OUT_SLIDING_FRACTION_CHANNEL[N_INPUTS];
#endif

/* The online study metrics over the completed steps' samples: the fields of
 * tpsmc.runtime.metrics.MetricAccumulator (FIELDS and, for N_INPUTS > 1, CHANNEL_FIELDS),
 * in its operation order. */
typedef struct {
    long long n, n_after, n_inside;
    double t_first, t_last, fx_last, fe_last, u_last[N_INPUTS];
    double ise_x, ise_x_c, ise_e, ise_e_c, tv_u, tv_u_c;   /* Neumaier sums */
    double max_abs_u, max_abs_sigma, settle_time, last_outside;
    int outside_last, diverged, nonfinite;
    /* per input channel (N_INPUTS > 1) */
    double ch_max_abs_u[N_INPUTS], ch_max_abs_sigma[N_INPUTS], ch_tv_u[N_INPUTS],
        ch_tv_u_c[N_INPUTS];
    long long ch_inside[N_INPUTS];
} MetricAcc;

/* The controller's outputs at one sample (tpsmc.runtime.control.ControlOutput). */
typedef struct {
    double u[N_INPUTS], u_eq[N_INPUTS], u_as[N_INPUTS], sigma[N_INPUTS], k[N_INPUTS];
} Output;

/* What an instance keeps across Reset and state changes, not part of its state: results
 * of pure functions of the parameters.  The last surface C found allowed (Assumption 2
 * over the TP domain, a check over the whole grid): runs of the same C skip it. */
typedef struct {
    double allowed_C[N_INPUTS * N_STATES];
    int has_allowed_C;
} ModelCache;

/* The communication point of the current outputs (model_calculate_outputs): its inputs,
 * weights and control, which the step from it takes over while the outputs are current. */
typedef struct {
    double t;
    double x[N_STATES], xd[N_STATES];   /* the inputs; xd_used(t) */
    double w[N_VERTICES];               /* the vertex weights at x (at a sample instant) */
    Output out;                         /* the outputs */
    Output computed;                    /* the law's control (at a sample instant) */
    int sampled;                        /* t is a sample instant */
} Point;

/* The controller's memory (tpsmc.runtime.control.ControllerState without t and
 * n_steps, which the glue keeps), and the metrics of the completed steps. */
typedef struct {
    double k[N_INPUTS];          /* adaptive switching gains */
    double integral[N_STATES];   /* int (A(p) x + B(p) u_eq) dt of (11) */
    double x_init[N_STATES];     /* x(t0), taken at the first step */
    int has_x_init;
    Output held;                 /* the outputs held since the last sample */
    int has_held;
    Output pending;              /* computation_delay = 1: the control of the last sample */
    int has_pending;
    double sample_start;         /* the first sample's time (has_held: taken) */
    double n_samples;            /* samples taken (a whole number) */
    int every_point;             /* sampling at every communication point */
    MetricAcc acc;
    Point point;                 /* where the current outputs were computed */
} ModelMemory;

#endif
