/* plant.c: see plant.h. */
#include <math.h>
#include "plant.h"

/* The defaults, each with its source (docs/firmware.md has the same table). "Data sheet" is the Actuonix L16
 * data sheet, Rev C, for the L16-50-63-12-P. */
void plant_default_params(plant_params_t *p)
{
    p->stroke_mm = 50.0;         /* data sheet: the -50 stroke */
    p->max_speed_mm_s = 20.0;    /* data sheet: 63:1, max speed (no load) 20 mm/s */
    p->lag_s = 0.030;            /* estimate: a small gearmotor's mechanical time constant (not in the data sheet) */
    p->backlash_mm = 0.25;       /* data sheet: mechanical backlash 0.25 mm */
    p->load = 0.10;              /* estimate: ~15 N on the data sheet's speed-force line (20 mm/s at 0 N, 10 mm/s
                                  * at 75 N): the screw's own friction plus the linkage */
    p->breakaway = 0.16;         /* estimate: static friction ~1.6x the running friction of a greased lead screw
                                  * (the data sheet gives none) */
    p->sag = 0.08;               /* TB6612FNG 0.5 ohm per switch (its data sheet, typ.) x 2 plus ~0.5 ohm of supply
                                  * and wiring, at the L16's 650 mA stall current: ~1 V of 12 V at full drive */
    p->stall_at_mm = -1.0;
    p->noise_mv = 3.0;           /* estimate: ATmega328P ADC, 5 kOhm pot, 100 nF at the pin (~0.6 LSB rms) */
    p->pwm_noise_mv = 5.0;       /* estimate: 650 mA of motor current through ~8 mOhm of shared ground return */
    p->pot_mv_at_0 = 250.0;      /* rig_config.h RIG_POT_MV_AT_0 / RIG_POT_MV_AT_STROKE (nominal) */
    p->pot_mv_at_stroke = 4750.0;
    p->pot_nonlin_pct = 2.0;     /* data sheet: feedback linearity less than 2.00 % */
    p->pot_shape = PLANT_POT_BOW;
    p->open_drift_mv_s = 50.0;   /* estimate: ~5 nA of pin leakage into the 100 nF filter capacitor (the ATmega328P
                                  * data sheet bounds input leakage at 1 uA) */
    p->swap_motor = 0;
    p->seed = 12345;
}

static double uniform01(plant_t *pl)
{
    /* xorshift32: deterministic for a given seed */
    uint32_t x = pl->rng;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    pl->rng = x;
    return ((double)x + 0.5) / 4294967296.0;
}

void plant_init(plant_t *pl, const plant_params_t *params, double start_mm)
{
    pl->p = *params;
    pl->rod_mm = start_mm;
    pl->motor_mm = start_mm;
    pl->speed_mm_s = 0.0;
    pl->drive = 0.0;
    pl->lo_stop_mm = 0.0;
    pl->hi_stop_mm = params->stroke_mm;
    /* The obstacle blocks the rod on whichever side of it the rod starts. */
    if (params->stall_at_mm >= 0.0) {
        if (start_mm < params->stall_at_mm)
            pl->hi_stop_mm = fmin(pl->hi_stop_mm, params->stall_at_mm);
        else
            pl->lo_stop_mm = fmax(pl->lo_stop_mm, params->stall_at_mm);
    }
    pl->stuck = 1;
    /* Scrambled and warmed up: xorshift32 from a small seed (0, 1, 2 ...) starts with tiny values, and the first
     * Gaussian draw would be a many-sigma outlier. */
    pl->rng = params->seed * 2654435761u ^ 0x9E3779B9u;
    if (!pl->rng)
        pl->rng = 1;
    for (int i = 0; i < 8; i++)
        (void)uniform01(pl);
    pl->sensor_open = 0;
    pl->open_held = 0;
    pl->open_mv = 0.0;
}

/* Below this the motor counts as at rest (stiction may hold it). */
#define STICK_MM_S 0.05

void plant_step(plant_t *pl, double drive, double dt_s)
{
    const plant_params_t *p = &pl->p;
    drive = fmax(-1.0, fmin(1.0, drive));
    if (p->swap_motor)
        drive = -drive;
    pl->drive = drive;
    double mag = fabs(drive);
    double breakaway = fmax(p->breakaway, p->load);
    /* Stiction: at rest the motor starts only once the drive exceeds the break-away fraction. */
    if (pl->stuck && mag > breakaway)
        pl->stuck = 0;
    if (pl->stuck) {
        pl->speed_mm_s = 0.0;
    } else {
        /* Running: the load eats part of the drive, whichever way the motor pushes; the supply sags with the
         * current, which grows with the drive. */
        double effective = mag > p->load ? drive - copysign(p->load, drive) : 0.0;
        double target_speed = effective * p->max_speed_mm_s * (1.0 - p->sag * mag);
        double a = p->lag_s > 0 ? 1.0 - exp(-dt_s / p->lag_s) : 1.0;
        double before = pl->speed_mm_s;
        pl->speed_mm_s += a * (target_speed - pl->speed_mm_s);
        /* Coming to rest (or through zero on a reversal) with less than the break-away drive: held again. */
        int crossed = (before > 0 && pl->speed_mm_s <= 0) || (before < 0 && pl->speed_mm_s >= 0);
        if (mag <= breakaway && (crossed || (fabs(pl->speed_mm_s) < STICK_MM_S && fabs(target_speed) < STICK_MM_S))) {
            pl->speed_mm_s = 0.0;
            pl->stuck = 1;
        }
    }
    pl->motor_mm += pl->speed_mm_s * dt_s;

    /* Backlash: the rod moves only once the motor side has taken up the play. */
    double half = p->backlash_mm / 2.0;
    if (pl->motor_mm > pl->rod_mm + half)
        pl->rod_mm = pl->motor_mm - half;
    else if (pl->motor_mm < pl->rod_mm - half)
        pl->rod_mm = pl->motor_mm + half;

    /* Hard stops: the rod stops dead and holds the motor side with it. */
    if (pl->rod_mm > pl->hi_stop_mm) {
        pl->rod_mm = pl->hi_stop_mm;
        pl->motor_mm = fmin(pl->motor_mm, pl->rod_mm + half);
        if (pl->speed_mm_s > 0)
            pl->speed_mm_s = 0;
    } else if (pl->rod_mm < pl->lo_stop_mm) {
        pl->rod_mm = pl->lo_stop_mm;
        pl->motor_mm = fmax(pl->motor_mm, pl->rod_mm - half);
        if (pl->speed_mm_s < 0)
            pl->speed_mm_s = 0;
    }

    /* An open wiper floats: the filter capacitor keeps its voltage, leaking slowly towards 0 V. */
    if (pl->sensor_open) {
        if (!pl->open_held) {
            pl->open_mv = plant_pot_clean_mv(pl, pl->rod_mm);
            pl->open_held = 1;
        }
        pl->open_mv = fmax(0.0, pl->open_mv - p->open_drift_mv_s * dt_s);
    } else {
        pl->open_held = 0;
    }
}


static double gauss(plant_t *pl)
{
    double u1 = uniform01(pl), u2 = uniform01(pl);
    return sqrt(-2.0 * log(u1)) * cos(2.0 * M_PI * u2);
}

double plant_pot_clean_mv(const plant_t *pl, double rod_mm)
{
    const plant_params_t *p = &pl->p;
    double span = p->pot_mv_at_stroke - p->pot_mv_at_0;
    double u = rod_mm / p->stroke_mm;
    double shape;
    switch (p->pot_shape) {
    case PLANT_POT_S: shape = sin(2.0 * M_PI * u); break;
    case PLANT_POT_WAVE: shape = sin(4.0 * M_PI * u); break;
    default: shape = 4.0 * u * (1.0 - u); break;
    }
    return p->pot_mv_at_0 + span * u + p->pot_nonlin_pct / 100.0 * span * shape;
}

void plant_bringup_table(const plant_t *pl, unsigned n, double vref_mv, uint16_t *x16, uint16_t *um)
{
    for (unsigned i = 0; i < n; i++) {
        double mm = 0.5 + 49.0 * i / (n - 1);
        x16[i] = (uint16_t)lround(plant_pot_clean_mv(pl, mm) * 1024.0 * 16.0 / vref_mv);
        um[i] = (uint16_t)lround(mm * 1000.0);
    }
}

double plant_pot_mv(plant_t *pl)
{
    const plant_params_t *p = &pl->p;
    if (pl->sensor_open) {
        if (!pl->open_held) {
            pl->open_mv = plant_pot_clean_mv(pl, pl->rod_mm);
            pl->open_held = 1;
        }
        /* the capacitor filters: a tenth of the connected wiper's noise */
        return pl->open_mv + (p->noise_mv > 0 ? 0.1 * p->noise_mv * gauss(pl) : 0.0);
    }
    double mv = plant_pot_clean_mv(pl, pl->rod_mm);
    double pwm = p->pwm_noise_mv * fabs(pl->drive);
    double sigma = sqrt(p->noise_mv * p->noise_mv + pwm * pwm);
    if (sigma > 0)
        mv += sigma * gauss(pl);
    return mv;
}
