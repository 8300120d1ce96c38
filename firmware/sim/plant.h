/* plant.h: a model of the pot-feedback lead-screw actuator (Actuonix L16-50-63-12-P), shared by the simavr
 * harness (rig_simavr.c), the in-process twin (firmware/twin, rig.sim) and the host controller tests
 * (firmware/tests), so all three exercise the same physics.
 *
 * drive (-1..1, the H-bridge duty with its sign) -> motor speed with a first-order lag; a running load that
 * opposes motion (the drive fraction needed to keep moving) and stiction (a larger break-away fraction needed to
 * start from rest); supply sag (speed falls as the drive, hence the current, rises); backlash between motor and
 * rod; hard end stops (the stroke ends and an optional obstacle). The wiper: a nonlinear pot of a chosen shape,
 * Gaussian noise that rises with the PWM duty, and an open wiper that floats (the filter capacitor holds its last
 * voltage, drifting slowly) instead of reading 0 V. Every default and its source: plant_default_params (plant.c)
 * and docs/firmware.md.
 */
#ifndef RIG_PLANT_H
#define RIG_PLANT_H

#include <stdint.h>

/* Shapes of the pot's deviation from a straight line, u = rod position / stroke (zero at both ends, so the
 * two-point end calibration hides it): */
#define PLANT_POT_BOW   0   /* 4u(1-u): reads high mid-stroke */
#define PLANT_POT_S     1   /* sin(2 pi u): high in the first half, low in the second */
#define PLANT_POT_WAVE  2   /* sin(4 pi u): two periods (a wavy track) */

typedef struct plant_params {
    double stroke_mm;        /* 50 */
    double max_speed_mm_s;   /* no-load speed at full drive */
    double lag_s;            /* motor speed time constant */
    double backlash_mm;      /* total play between motor side and rod */
    double load;             /* 0..1: drive fraction eaten by the running (kinetic) friction and load */
    double breakaway;        /* 0..1: drive fraction needed to start from rest (stiction); below load means load */
    double sag;              /* 0..1: fraction of the speed lost at full drive to supply/driver sag */
    double stall_at_mm;      /* hard obstacle position, or < 0 for none */
    double noise_mv;         /* rms noise on the wiper voltage, motor off */
    double pwm_noise_mv;     /* rms noise added at full duty (in quadrature, in proportion to |drive|) */
    double pot_mv_at_0;      /* wiper voltage at 0 mm and at the full stroke */
    double pot_mv_at_stroke;
    double pot_nonlin_pct;   /* peak deviation from the line, % of the span (shape: pot_shape) */
    int pot_shape;           /* PLANT_POT_* */
    double open_drift_mv_s;  /* an open wiper's drift towards 0 V (leakage into the filter capacitor) */
    int swap_motor;          /* 1: the motor leads swapped at the bridge (the rod runs against the drive) */
    uint32_t seed;
} plant_params_t;

typedef struct plant {
    plant_params_t p;
    double motor_mm;         /* motor/nut side of the backlash */
    double rod_mm;           /* rod position: what the pot measures */
    double speed_mm_s;       /* motor-side speed */
    double drive;            /* the last drive applied (-1..1, after swap_motor), for the PWM noise */
    double lo_stop_mm, hi_stop_mm;
    int stuck;               /* at rest and held by stiction */
    uint32_t rng;
    int sensor_open;         /* wiper disconnected: the voltage floats (open_mv) */
    int open_held;           /* open_mv holds the voltage the wiper had when it opened */
    double open_mv;
} plant_t;

/* Defaults: L16-50-63-12-P at 12 V (Actuonix L16 data sheet Rev C), lightly loaded; sources in plant.c. */
void plant_default_params(plant_params_t *p);
void plant_init(plant_t *pl, const plant_params_t *params, double start_mm);
/* Advance dt_s seconds with the given drive (-1..1, as the bridge outputs it). */
void plant_step(plant_t *pl, double drive, double dt_s);
/* The wiper's noiseless voltage at a rod position (mV): the line through pot_mv_at_0/_stroke plus the
 * nonlinearity. */
double plant_pot_clean_mv(const plant_t *pl, double rod_mm);
/* The table `rig actuator bringup` leaves with a perfect reference: n points evenly over 0.5..49.5 mm, each the
 * noise-free pot's reading (1/16 ADC counts at vref_mv) and the position (um). What both twins boot calibrated
 * with (rig_simavr --calibrated 1, sim://?calibrated=1). */
void plant_bringup_table(const plant_t *pl, unsigned n, double vref_mv, uint16_t *x16, uint16_t *um);
/* Wiper voltage now (mV), noise included: draw one sample per ADC conversion. */
double plant_pot_mv(plant_t *pl);

#endif
