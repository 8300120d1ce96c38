/* host_hal.c: the host HAL of the in-process twin and its C API (twin.h).
 *
 * The HAL (hal.h) has no context pointer, so every API call first points a thread-local `cur` at its twin: the
 * firmware code only runs inside these calls, so twins on different threads never see each other.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "twin.h"
#include "controller.h"
#include "protocol.h"
#include "rig_config.h"

#define TX_CAP   65536u
#define RX_CAP   4096u
#define LED_CAP  4096u
#define EEPROM_BYTES 1024u
#define PLANT_STEP_US 100u
#define ADC_CONVERSION_US 104.0   /* 13 ADC clocks at 16 MHz / 128: the Uno's free-running ADC */

#define ROD_HISTORY_MS 256     /* how far back a late camera exposure can ask where the rod was */

struct rig_twin {
    plant_t plant;
    double rod_prev_mm;       /* the rod a millisecond before now_ms (twin_rod_at: the rod between ticks) */
    double rod_hist_mm[ROD_HISTORY_MS];   /* the rod at each of the last ms ticks, by now_ms % ROD_HISTORY_MS */
    rig_controller_t ctl;
    rig_protocol_t proto;
    uint32_t now_ms;
    int16_t output;
    uint8_t enable, led;
    /* ADC0 oversampling, as the sketch's ISR: conversions accumulate until the control step takes the mean */
    uint32_t adc_sum;
    uint16_t adc_count, adc_last_x16;
    double adc_next_us;       /* time of the next conversion's end, from the start of the current ms */
    uint8_t rx[RX_CAP];
    size_t rx_pos, rx_len;
    uint8_t tx[TX_CAP];
    uint32_t tx_ms[TX_CAP];
    size_t tx_len;
    uint32_t led_ms[LED_CAP];
    uint8_t led_level[LED_CAP];
    size_t led_len;
    uint8_t eeprom[EEPROM_BYTES];
};

static __thread rig_twin_t *cur;

static uint32_t h_millis(void) { return cur->now_ms; }

static uint16_t adc_conversion(void)
{
    /* The AVR's ideal transfer rounds (first transition at 0.5 LSB), 10 bits. */
    double counts = floor(plant_pot_mv(&cur->plant) * 1024.0 / RIG_ADC_VREF_MV + 0.5);
    return (uint16_t)(counts < 0 ? 0 : counts > 1023 ? 1023 : counts);
}

static uint16_t h_read_position_x16(void)
{
    if (cur->adc_count > 0)
        cur->adc_last_x16 = (uint16_t)((cur->adc_sum * 16UL + cur->adc_count / 2u) / cur->adc_count);
    cur->adc_sum = 0;
    cur->adc_count = 0;
    return cur->adc_last_x16;
}

static void h_set_output(int16_t out)
{
    if (out > RIG_OUTPUT_MAX) out = RIG_OUTPUT_MAX;
    if (out < -RIG_OUTPUT_MAX) out = -RIG_OUTPUT_MAX;
    cur->output = out;
}

static void h_serial_write(const uint8_t *buf, uint8_t len)
{
    for (uint8_t i = 0; i < len && cur->tx_len < TX_CAP; i++) {
        cur->tx[cur->tx_len] = buf[i];
        cur->tx_ms[cur->tx_len] = cur->now_ms;
        cur->tx_len++;
    }
}

static int16_t h_serial_read(void)
{
    return cur->rx_pos < cur->rx_len ? cur->rx[cur->rx_pos++] : -1;
}

static void h_set_enable(uint8_t on) { cur->enable = on ? 1 : 0; }

static void h_set_led(uint8_t on)
{
    on = on ? 1 : 0;
    if (on != cur->led && cur->led_len < LED_CAP) {
        cur->led_ms[cur->led_len] = cur->now_ms;
        cur->led_level[cur->led_len] = on;
        cur->led_len++;
    }
    cur->led = on;
}

static uint8_t h_eeprom_read(uint16_t addr) { return addr < EEPROM_BYTES ? cur->eeprom[addr] : 0xFF; }

static void h_eeprom_write(uint16_t addr, uint8_t value)
{
    if (addr < EEPROM_BYTES)
        cur->eeprom[addr] = value;
}

static const rig_hal_t host_hal = {
    h_millis, h_read_position_x16, h_set_output, h_serial_write, h_serial_read,
    h_set_enable, h_set_led, h_eeprom_read, h_eeprom_write,
};

/* The H-bridge duty the Arduino core's analogWrite gives: 0 and 255 are plain pin levels, anything between is
 * fast PWM with (value + 1) / 256 duty (what the simavr harness reads from Timer0). STBY low: nothing. */
static double bridge_drive(const rig_twin_t *t)
{
    if (!t->enable || t->output == 0)
        return 0.0;
    int mag = t->output < 0 ? -t->output : t->output;
    double duty = mag >= 255 ? 1.0 : (mag + 1) / 256.0;
    return t->output < 0 ? -duty : duty;
}

static void boot(rig_twin_t *t)
{
    t->now_ms = 0;
    for (unsigned k = 0; k < ROD_HISTORY_MS; k++)   /* device time restarts: the history from here on */
        t->rod_hist_mm[k] = t->plant.rod_mm;
    t->output = 0;
    t->enable = 0;
    t->adc_sum = 0;
    t->adc_count = 0;
    t->adc_next_us = ADC_CONVERSION_US;
    t->rx_pos = t->rx_len = 0;
    /* the sketch's adc_start(): one blocking conversion so the first control step has a reading */
    t->adc_last_x16 = (uint16_t)(adc_conversion() * 16);
    controller_init(&t->ctl, &host_hal);
    protocol_init(&t->proto, &host_hal, &t->ctl);
    protocol_tick(&t->proto);   /* as the sketch's setup(): device time 0, the LED's first bit starts there */
}

rig_twin_t *twin_create(const plant_params_t *params, double start_mm)
{
    rig_twin_t *t = calloc(1, sizeof *t);
    if (!t)
        return NULL;
    cur = t;
    plant_init(&t->plant, params, start_mm);
    t->rod_prev_mm = t->plant.rod_mm;
    memset(t->eeprom, 0xFF, sizeof t->eeprom);
    t->led = 0;
    boot(t);
    return t;
}

void twin_destroy(rig_twin_t *t)
{
    if (cur == t)
        cur = NULL;
    free(t);
}

void twin_reset(rig_twin_t *t)
{
    cur = t;
    boot(t);
}

size_t twin_feed(rig_twin_t *t, const uint8_t *data, size_t len)
{
    if (t->rx_pos == t->rx_len)
        t->rx_pos = t->rx_len = 0;
    if (t->rx_pos > 0) {   /* compact */
        memmove(t->rx, t->rx + t->rx_pos, t->rx_len - t->rx_pos);
        t->rx_len -= t->rx_pos;
        t->rx_pos = 0;
    }
    size_t n = len < RX_CAP - t->rx_len ? len : RX_CAP - t->rx_len;
    memcpy(t->rx + t->rx_len, data, n);
    t->rx_len += n;
    return n;
}

void twin_poll(rig_twin_t *t)
{
    cur = t;
    protocol_poll(&t->proto);
}

uint32_t twin_step(rig_twin_t *t, uint32_t n_ms)
{
    cur = t;
    for (uint32_t k = 0; k < n_ms; k++) {
        /* the millisecond passes: the plant under the drive set at the last control step, the ADC converting */
        double drive = bridge_drive(t);
        t->rod_prev_mm = t->plant.rod_mm;
        for (unsigned us = PLANT_STEP_US; us <= 1000u; us += PLANT_STEP_US) {
            plant_step(&t->plant, drive, PLANT_STEP_US * 1e-6);
            while (t->adc_next_us <= (double)us) {
                if (t->adc_count < 255) {
                    t->adc_sum += adc_conversion();
                    t->adc_count++;
                }
                t->adc_next_us += ADC_CONVERSION_US;
            }
        }
        t->adc_next_us -= 1000.0;
        t->now_ms++;
        t->rod_hist_mm[t->now_ms % ROD_HISTORY_MS] = t->plant.rod_mm;
        /* the sketch's loop(): the bytes received meanwhile, then the control tick, then telemetry and the LED */
        protocol_poll(&t->proto);
        uint8_t event = controller_step(&t->ctl);
        if (event)
            protocol_send_event(&t->proto, event);
        protocol_tick(&t->proto);
    }
    return t->now_ms;
}

double twin_rod_at(const rig_twin_t *t, double ms_after)
{
    if (ms_after >= 0) {
        /* the last millisecond's motion carried on: the rod moves smoothly within a millisecond (tens of nm off) */
        ms_after = ms_after > 1 ? 1 : ms_after;
        return t->plant.rod_mm + (t->plant.rod_mm - t->rod_prev_mm) * ms_after;
    }
    /* in the past: between the two ticks around it (the oldest kept, further back) */
    double back = -ms_after > ROD_HISTORY_MS - 2 ? ROD_HISTORY_MS - 2 : -ms_after;
    uint32_t k = (uint32_t)back;                 /* whole ms before now_ms: between ticks now-k-1 and now-k */
    double frac = back - k;
    double a = t->rod_hist_mm[(t->now_ms - k) % ROD_HISTORY_MS];
    double b = t->rod_hist_mm[(t->now_ms - k - 1) % ROD_HISTORY_MS];
    return a + (b - a) * frac;
}

size_t twin_take(rig_twin_t *t, uint8_t *bytes, uint32_t *ms, size_t cap)
{
    size_t n = t->tx_len < cap ? t->tx_len : cap;
    memcpy(bytes, t->tx, n);
    memcpy(ms, t->tx_ms, n * sizeof *ms);
    memmove(t->tx, t->tx + n, t->tx_len - n);
    memmove(t->tx_ms, t->tx_ms + n, (t->tx_len - n) * sizeof *ms);
    t->tx_len -= n;
    return n;
}

size_t twin_take_led(rig_twin_t *t, uint32_t *ms, uint8_t *level, size_t cap)
{
    size_t n = t->led_len < cap ? t->led_len : cap;
    memcpy(ms, t->led_ms, n * sizeof *ms);
    memcpy(level, t->led_level, n);
    memmove(t->led_ms, t->led_ms + n, (t->led_len - n) * sizeof *ms);
    memmove(t->led_level, t->led_level + n, t->led_len - n);
    t->led_len -= n;
    return n;
}

void twin_truth(const rig_twin_t *t, twin_truth_t *o)
{
    const rig_controller_t *c = &t->ctl;
    const rig_protocol_stats_t *s = &t->proto.stats;
    memset(o, 0, sizeof *o);
    o->rod_mm = t->plant.rod_mm;
    o->motor_mm = t->plant.motor_mm;
    o->speed_mm_s = t->plant.speed_mm_s;
    o->now_ms = t->now_ms;
    o->last_host_ms = c->last_host_ms;
    o->position_um = c->position_um;
    o->target_um = c->target_um;
    o->min_um = c->min_um;
    o->max_um = c->max_um;
    o->max_speed_um_s = c->max_speed_um_s;
    o->output = t->output;
    o->adc_x16 = c->adc_x16;
    o->watchdog_ms = c->watchdog_ms;
    o->telemetry_ms = t->proto.telemetry_ms;
    o->state = c->state;
    o->faults = c->faults;
    o->enable = t->enable;
    o->led = t->led;
    o->cal_count = c->cal.count;
    o->sensor_open = (uint8_t)t->plant.sensor_open;
    o->frames_ok = s->frames_ok;
    o->duplicates = s->duplicates;
    o->bad_crc = s->bad_crc;
    o->bad_cobs = s->bad_cobs;
    o->too_short = s->too_short;
    o->too_long = s->too_long;
    o->kp = c->kp;
    o->ki = c->ki;
    o->kd = c->kd;
}

static uint8_t copy_cal(const rig_calibration_t *cal, uint16_t *x16, uint16_t *um)
{
    for (unsigned i = 0; i < RIG_CAL_MAX_POINTS; i++) {
        x16[i] = cal->x16[i];
        um[i] = cal->um[i];
    }
    return cal->count;
}

uint8_t twin_calibration(const rig_twin_t *t, uint16_t *x16, uint16_t *um)
{
    return copy_cal(&t->ctl.cal, x16, um);
}

uint8_t twin_eeprom_calibration(rig_twin_t *t, uint16_t *x16, uint16_t *um)
{
    rig_calibration_t cal;
    cur = t;
    calibration_load(&cal, &host_hal);
    return copy_cal(&cal, x16, um);
}

void twin_set_sensor_open(rig_twin_t *t, int open)
{
    t->plant.sensor_open = open ? 1 : 0;
}

void twin_bringup_table(const rig_twin_t *t, uint16_t *x16, uint16_t *um)
{
    plant_bringup_table(&t->plant, RIG_CAL_MAX_POINTS, RIG_ADC_VREF_MV, x16, um);
}

size_t twin_sizeof_truth(void) { return sizeof(twin_truth_t); }
size_t twin_sizeof_params(void) { return sizeof(plant_params_t); }
