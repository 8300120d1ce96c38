/* plant.h: a model of the pot-feedback lead-screw actuator (Actuonix L16-like), shared by the simavr harness
 * (rig_simavr.c) and the host controller tests (firmware/tests), so both exercise the same physics.
 *
 * drive (-1..1, the H-bridge duty with its sign) -> motor speed with a first-order lag, a load that opposes
 * motion (the drive fraction needed to move at all), backlash between motor and rod, hard end stops (the
 * stroke ends and an optional obstacle), and a pot voltage with Gaussian noise.
 */
#ifndef RIG_PLANT_H
#define RIG_PLANT_H

#include <stdint.h>

typedef struct plant_params {
    double stroke_mm;        /* 50 */
    double max_speed_mm_s;   /* no-load speed at full drive */
    double lag_s;            /* motor speed time constant */
    double backlash_mm;      /* total play between motor side and rod */
    double load;             /* 0..1: drive fraction eaten by the opposing force */
    double stall_at_mm;      /* hard obstacle position, or < 0 for none */
    double noise_mv;         /* rms noise on the wiper voltage */
    double pot_mv_at_0;      /* wiper voltage at 0 mm and at the full stroke */
    double pot_mv_at_stroke;
    uint32_t seed;
} plant_params_t;

typedef struct plant {
    plant_params_t p;
    double motor_mm;         /* motor/nut side of the backlash */
    double rod_mm;           /* rod position: what the pot measures */
    double speed_mm_s;       /* motor-side speed */
    double lo_stop_mm, hi_stop_mm;
    uint32_t rng;
    int sensor_open;         /* wiper disconnected: reads 0 V */
} plant_t;

/* Defaults: L16-50-63 at 12 V, lightly loaded. */
void plant_default_params(plant_params_t *p);
void plant_init(plant_t *pl, const plant_params_t *params, double start_mm);
/* Advance dt_s seconds with the given drive (-1..1). */
void plant_step(plant_t *pl, double drive, double dt_s);
/* Wiper voltage now (mV), noise included: draw one sample per ADC conversion. */
double plant_pot_mv(plant_t *pl);

#endif
