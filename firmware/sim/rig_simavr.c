/* rig_simavr: firmware-in-the-loop harness. Runs the real firmware ELF in simavr (ATmega328P, 16 MHz) paced
 * to real time, bridges UART0 to a pseudo-terminal, and closes the loop through the actuator plant
 * (plant.c): the H-bridge duty is read from Timer0 (OCR0A/OCR0B and their COM bits, or the plain pin level),
 * the wiper voltage is written into ADC0 at every conversion start.
 *
 *   rig_simavr firmware/build/rig_actuator.elf [--lag-ms 30] [--max-speed 20] [--backlash 0.25] [--load 0.1]
 *              [--breakaway 0.16] [--sag 0.08] [--start-mm 5] [--stall-at MM] [--noise-mv 3] [--pwm-noise-mv 5]
 *              [--pot-nonlin-pct 2] [--pot-shape bow|s|wave] [--open-drift-mv-s 50] [--seed N] [--log FILE]
 *              [--swap-motor [1]] [--pot-bow-pct P] [--led-log FILE] [--truth FILE] [--calibrated]
 * (defaults: plant.c plant_default_params, the Actuonix L16 data sheet; docs/firmware.md)
 *
 * The TB6612's STBY (D7) gates the drive: low (or D7 an input: the board's pull-down), the outputs are off.
 * --swap-motor: the motor leads swapped at the bridge (the rod runs the wrong way). --pot-bow-pct P: the same as
 * --pot-nonlin-pct P --pot-shape bow (the wiper reads P % of the span high mid-stroke, P * 4u(1-u), u = stroke
 * fraction): a pot nonlinearity for the feedback calibration to recover (the L16 data sheet allows up to 2 %). --led-log FILE: one line per sync-LED
 * (D8) edge, "t_ms level", t_ms the simulated time since the last AVR reset (what millis() counts). --truth
 * FILE: the plant's true state, rewritten in place every 10 ms of simulated time:
 * "t_s rod_mm motor_mm led\n" (a measuring reference for `rig actuator bringup --reference sim`).
 *
 * --calibrated: the EEPROM holds what `rig actuator bringup` leaves with a perfect reference (12 points over the
 * stroke, 0.5..49.5 mm, from the plant's noise-free pot), written by the firmware's own calibration_store: a rig
 * after bring-up. Without it the EEPROM is blank (erased, 0xFF), as a new Uno's, and the firmware runs on the
 * rig_config.h two-point nominal (uncalibrated: up to ~1 mm off with the default 2 % pot bow).
 *
 * stdout carries exactly one line, "PTY /dev/pts/N" (flushed); everything else goes to stderr.
 * SIGUSR1 resets the AVR (the plant keeps its state); SIGINT/SIGTERM end the run, and so does the death of
 * the process that started it.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_irq.h>
#include <sim_io.h>
#include <sim_time.h>
#include <sim_cycle_timers.h>
#include <avr_uart.h>
#include <avr_adc.h>
#include <avr_ioport.h>
#include <avr_eeprom.h>

#include "calibration.h"
#include "plant.h"

#define PLANT_PERIOD_US 100u
#define ADC_VREF_MV 5000.0

/* ATmega328P data-space addresses (io + 0x20) read for the H-bridge duty. */
#define REG_DDRD   0x2A
#define REG_PORTD  0x2B
#define PIN_STBY   7   /* D7 = PD7: TB6612FNG STBY */
#define REG_TCCR0A 0x44
#define REG_OCR0A  0x47
#define REG_OCR0B  0x48
#define BIT_COM0A1 7
#define BIT_COM0B1 5
#define PIN_IN1    5   /* D5 = PD5 = OC0B: extend */
#define PIN_IN2    6   /* D6 = PD6 = OC0A: retract */
#define REG_UCSR0B 0xC1
#define BIT_RXEN0  4

static volatile sig_atomic_t stop_requested, reset_requested;
static avr_t *avr;
static plant_t plant;
static avr_irq_t *adc0_irq, *uart_in_irq;
static int uart_xoff;           /* simavr's 64-byte RX FIFO is full: hold bytes back */
static int pty_master = -1;
static uint8_t in_buf[4096];    /* host -> AVR, waiting for room in the UART FIFO */
static size_t in_len, in_pos;
static uint8_t out_buf[65536];  /* AVR -> host, waiting for room in the pty */
static size_t out_len;
static unsigned long bytes_to_avr, bytes_from_avr, bytes_dropped;
static FILE *log_file;
static double drive_now;
static uint32_t plant_ticks;
static FILE *led_log;
static int truth_fd = -1;
static avr_cycle_count_t reset_cycle;   /* avr->cycle at the last reset: the firmware's time zero */
static int led_level;

static void on_signal(int sig)
{
    if (sig == SIGUSR1)
        reset_requested = 1;
    else
        stop_requested = 1;
}

/* --calibrated: the record the firmware's calibration_store writes, built in this image and then copied into
 * simavr's EEPROM (the firmware reads it at boot like a real one). */
static uint8_t ee_image[RIG_CAL_EEPROM_ADDR + RIG_CAL_EEPROM_BYTES];
static uint8_t ee_read(uint16_t addr) { return addr < sizeof ee_image ? ee_image[addr] : 0xFF; }
static void ee_write(uint16_t addr, uint8_t value)
{
    if (addr < sizeof ee_image)
        ee_image[addr] = value;
}

static void install_calibration(void)
{
    rig_calibration_t cal = {.count = RIG_CAL_MAX_POINTS};
    plant_bringup_table(&plant, RIG_CAL_MAX_POINTS, ADC_VREF_MV, cal.x16, cal.um);
    rig_hal_t hal = {.eeprom_read = ee_read, .eeprom_write = ee_write};
    calibration_store(&cal, &hal);
    avr_eeprom_desc_t desc = {.ee = ee_image + RIG_CAL_EEPROM_ADDR, .offset = RIG_CAL_EEPROM_ADDR,
                              .size = RIG_CAL_EEPROM_BYTES};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &desc);
}

static void quiet_logger(avr_t *a, const int level, const char *fmt, va_list ap)
{
    if (!a || a->log >= level)
        vfprintf(stderr, fmt, ap);
}

static double pin_duty(uint8_t tccr0a, int com_bit, uint8_t ocr, int pin)
{
    if (!(avr->data[REG_DDRD] & (1 << pin)))
        return 0.0;                          /* input: the H-bridge input floats low (pull-down) */
    if (tccr0a & (1 << com_bit))
        return (ocr + 1) / 256.0;            /* fast PWM, non-inverting (Arduino's Timer0 setup) */
    return (avr->data[REG_PORTD] & (1 << pin)) ? 1.0 : 0.0;
}

static avr_cycle_count_t plant_tick(avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)param;
    uint8_t tccr0a = a->data[REG_TCCR0A];
    drive_now = pin_duty(tccr0a, BIT_COM0B1, a->data[REG_OCR0B], PIN_IN1)
              - pin_duty(tccr0a, BIT_COM0A1, a->data[REG_OCR0A], PIN_IN2);
    /* STBY low, or D7 left an input (the board pulls it down): the bridge outputs are off. */
    if (!(a->data[REG_DDRD] & (1 << PIN_STBY)) || !(a->data[REG_PORTD] & (1 << PIN_STBY)))
        drive_now = 0.0;
    plant_step(&plant, drive_now, PLANT_PERIOD_US * 1e-6);
    if (truth_fd >= 0 && plant_ticks % (10000 / PLANT_PERIOD_US) == 0) {
        char line[80];
        int n = snprintf(line, sizeof line, "%.4f %.5f %.5f %d", (a->cycle - reset_cycle) / (double)a->frequency,
                         plant.rod_mm, plant.motor_mm, led_level);
        memset(line + n, ' ', sizeof line - 1 - (size_t)n);
        line[sizeof line - 1] = '\n';
        if (pwrite(truth_fd, line, sizeof line, 0) != (ssize_t)sizeof line)
            fprintf(stderr, "rig_simavr: cannot write the truth file: %s\n", strerror(errno));
    }
    plant_ticks++;
    if (log_file && plant_ticks % (1000 / PLANT_PERIOD_US) == 0)
        fprintf(log_file, "%.4f,%.4f,%.4f,%.5f,%.5f\n", plant_ticks * PLANT_PERIOD_US * 1e-6, drive_now,
                plant.speed_mm_s, plant.motor_mm, plant.rod_mm);
    return when + avr_usec_to_cycles(a, PLANT_PERIOD_US);
}

static void write_adc(void)
{
    /* A real AVR's ideal transfer rounds (first transition at 0.5 LSB, code = round(V * 1024 / Vref));
     * simavr truncates mV * 1023 / Vref. Shift and scale so the codes match the hardware's. */
    double lsb_mv = ADC_VREF_MV / 1024.0;
    double mv = plant_pot_mv(&plant);
    mv = (mv + 0.5 * lsb_mv) * 1024.0 / 1023.0;
    mv = fmax(0.0, fmin(ADC_VREF_MV, mv));
    avr_raise_irq(adc0_irq, (uint32_t)lround(mv));
}

static void on_adc_trigger(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    write_adc(); /* one fresh noisy sample per conversion: the noise dithers the oversampling */
}

static void on_led_pin(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    int level = value != 0;
    if (level == led_level)
        return;
    led_level = level;
    if (led_log) {
        fprintf(led_log, "%.3f %d\n", (avr->cycle - reset_cycle) * 1000.0 / avr->frequency, level);
        fflush(led_log);
    }
}

static void on_uart_out(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    bytes_from_avr++;
    if (out_len < sizeof out_buf)
        out_buf[out_len++] = (uint8_t)value;
    else
        bytes_dropped++;
}

static void on_uart_xon(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    uart_xoff = 0;
}

static void on_uart_xoff(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    uart_xoff = value != 0;
}

static void pump_io(void)
{
    if (in_pos == in_len) {
        in_pos = in_len = 0;
        ssize_t n = read(pty_master, in_buf, sizeof in_buf);
        if (n > 0)
            in_len = (size_t)n;
    }
    /* Hold host bytes until the firmware has enabled its receiver (simavr drops them before that, e.g.
     * during the first microseconds after a reset). */
    while (!uart_xoff && in_pos < in_len && (avr->data[REG_UCSR0B] & (1 << BIT_RXEN0))) {
        bytes_to_avr++;
        avr_raise_irq(uart_in_irq, in_buf[in_pos++]);
    }
    if (out_len) {
        ssize_t n = write(pty_master, out_buf, out_len);
        if (n > 0) {
            memmove(out_buf, out_buf + n, out_len - (size_t)n);
            out_len -= (size_t)n;
        } else if (n < 0 && errno != EAGAIN && errno != EINTR) {
            bytes_dropped += out_len; /* nobody can take them */
            out_len = 0;
        }
    }
}

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static void usage(void)
{
    fprintf(stderr,
            "usage: rig_simavr FIRMWARE.elf [--lag-ms MS] [--max-speed MM_S] [--backlash MM] [--load FRACTION]\n"
            "                  [--breakaway FRACTION] [--sag FRACTION] [--start-mm MM] [--stall-at MM]\n"
            "                  [--noise-mv MV] [--pwm-noise-mv MV] [--pot-nonlin-pct P] [--pot-shape bow|s|wave]\n"
            "                  [--open-drift-mv-s MV_S] [--seed N] [--log FILE]\n"
            "                  [--swap-motor [1]] [--pot-bow-pct P] [--led-log FILE] [--truth FILE] [--calibrated]\n");
}

static int parse_double(const char *opt, const char *s, double lo, double hi, double *out)
{
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (errno || end == s || *end || !(v >= lo && v <= hi)) {
        fprintf(stderr, "rig_simavr: error: %s %s: expected a number in [%g, %g]\n", opt, s, lo, hi);
        return -1;
    }
    *out = v;
    return 0;
}

int main(int argc, char **argv)
{
    plant_params_t params;
    plant_default_params(&params);
    double start_mm = 5.0, seed = params.seed;
    const char *elf = NULL, *log_path = NULL, *led_path = NULL, *truth_path = NULL;
    int calibrated = 0;

    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (a[0] != '-') {
            elf = a;
            continue;
        }
        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            usage();
            return 0;
        }
        if (!strcmp(a, "--calibrated")) {   /* a flag, or --calibrated 0|1 (simavr://?calibrated=1) */
            calibrated = 1;
            if (i + 1 < argc && (!strcmp(argv[i + 1], "0") || !strcmp(argv[i + 1], "1")))
                calibrated = atoi(argv[++i]);
            continue;
        }
        if (!strcmp(a, "--swap-motor")) {   /* a flag, or --swap-motor 0|1 (simavr://?swap_motor=1) */
            params.swap_motor = 1;
            if (i + 1 < argc && (!strcmp(argv[i + 1], "0") || !strcmp(argv[i + 1], "1")))
                params.swap_motor = atoi(argv[++i]);
            continue;
        }
        if (i + 1 >= argc) {
            fprintf(stderr, "rig_simavr: error: %s needs a value\n", a);
            return 2;
        }
        const char *v = argv[++i];
        double lag_ms;
        int bad = 0;
        if (!strcmp(a, "--lag-ms")) {
            bad = parse_double(a, v, 0, 10000, &lag_ms);
            params.lag_s = lag_ms / 1000.0;
        } else if (!strcmp(a, "--max-speed")) bad = parse_double(a, v, 0.1, 1000, &params.max_speed_mm_s);
        else if (!strcmp(a, "--backlash")) bad = parse_double(a, v, 0, 10, &params.backlash_mm);
        else if (!strcmp(a, "--load")) bad = parse_double(a, v, 0, 1, &params.load);
        else if (!strcmp(a, "--start-mm")) bad = parse_double(a, v, 0, params.stroke_mm, &start_mm);
        else if (!strcmp(a, "--stall-at")) bad = parse_double(a, v, 0, params.stroke_mm, &params.stall_at_mm);
        else if (!strcmp(a, "--noise-mv")) bad = parse_double(a, v, 0, 1000, &params.noise_mv);
        else if (!strcmp(a, "--seed")) bad = parse_double(a, v, 1, 4294967295.0, &seed);
        else if (!strcmp(a, "--log")) log_path = v;
        else if (!strcmp(a, "--breakaway")) bad = parse_double(a, v, 0, 1, &params.breakaway);
        else if (!strcmp(a, "--sag")) bad = parse_double(a, v, 0, 0.9, &params.sag);
        else if (!strcmp(a, "--pwm-noise-mv")) bad = parse_double(a, v, 0, 1000, &params.pwm_noise_mv);
        else if (!strcmp(a, "--open-drift-mv-s")) bad = parse_double(a, v, 0, 100000, &params.open_drift_mv_s);
        else if (!strcmp(a, "--pot-nonlin-pct")) bad = parse_double(a, v, -10, 10, &params.pot_nonlin_pct);
        else if (!strcmp(a, "--pot-bow-pct")) {
            bad = parse_double(a, v, -10, 10, &params.pot_nonlin_pct);
            params.pot_shape = PLANT_POT_BOW;
        } else if (!strcmp(a, "--pot-shape")) {
            double shape;
            if (!strcmp(v, "bow")) params.pot_shape = PLANT_POT_BOW;
            else if (!strcmp(v, "s")) params.pot_shape = PLANT_POT_S;
            else if (!strcmp(v, "wave")) params.pot_shape = PLANT_POT_WAVE;
            else if (!(bad = parse_double(a, v, 0, 2, &shape)) && shape == floor(shape)) params.pot_shape = (int)shape;
            else {
                fprintf(stderr, "rig_simavr: error: --pot-shape %s: expected bow, s, wave (or 0, 1, 2)\n", v);
                bad = 1;
            }
        }
        else if (!strcmp(a, "--led-log")) led_path = v;
        else if (!strcmp(a, "--truth")) truth_path = v;
        else {
            fprintf(stderr, "rig_simavr: error: unknown option %s\n", a);
            usage();
            return 2;
        }
        if (bad)
            return 2;
    }
    if (!elf) {
        usage();
        return 2;
    }
    params.seed = (uint32_t)seed;

    /* Keep stdout for the PTY line alone: simavr prints chatter with printf, send all of it to stderr. */
    int out_fd = dup(STDOUT_FILENO);
    dup2(STDERR_FILENO, STDOUT_FILENO);
    FILE *out = fdopen(out_fd, "w");

    avr_global_logger_set(quiet_logger);
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (access(elf, R_OK) != 0 || elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "rig_simavr: error: cannot load firmware %s: build it with `make -C firmware`\n", elf);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) {
        fprintf(stderr, "rig_simavr: error: simavr has no atmega328p core\n");
        return 2;
    }
    avr_init(avr);
    avr->log = LOG_WARNING;
    avr_load_firmware(avr, &fw);
    avr->frequency = 16000000;
    avr->vcc = avr->avcc = avr->aref = 5000;

    /* UART0: no console echo of the binary stream, no usleep in RX polling. */
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POOL_SLEEP);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in_irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_uart_xoff, NULL);

    plant_init(&plant, &params, start_mm);
    if (calibrated)
        install_calibration();
    adc0_irq = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER), on_adc_trigger, NULL);
    write_adc();
    avr_cycle_timer_register_usec(avr, PLANT_PERIOD_US, plant_tick, NULL);

    if (log_path) {
        log_file = fopen(log_path, "w");
        if (!log_file) {
            fprintf(stderr, "rig_simavr: error: cannot write log %s: %s\n", log_path, strerror(errno));
            return 2;
        }
        fprintf(log_file, "t_s,drive,speed_mm_s,motor_mm,rod_mm\n");
    }
    if (led_path && !(led_log = fopen(led_path, "w"))) {
        fprintf(stderr, "rig_simavr: error: cannot write LED log %s: %s\n", led_path, strerror(errno));
        return 2;
    }
    if (truth_path && (truth_fd = open(truth_path, O_WRONLY | O_CREAT | O_TRUNC, 0644)) < 0) {
        fprintf(stderr, "rig_simavr: error: cannot write truth file %s: %s\n", truth_path, strerror(errno));
        return 2;
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 0), on_led_pin, NULL);
    reset_cycle = avr->cycle;

    /* The pty: raw (no echo, no line discipline), the slave kept open so the master never sees EIO while
     * no host is attached. */
    int slave;
    char name[128];
    if (openpty(&pty_master, &slave, name, NULL, NULL) != 0) {
        fprintf(stderr, "rig_simavr: error: openpty: %s\n", strerror(errno));
        return 2;
    }
    struct termios tio;
    tcgetattr(slave, &tio);
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGUSR1, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    fprintf(out, "PTY %s\n", name);
    fflush(out);
    fprintf(stderr, "rig_simavr: %s on %s (lag %.0f ms, max %.1f mm/s, backlash %.3f mm, load %.2f, start %.2f mm%s)\n",
            elf, name, params.lag_s * 1000, params.max_speed_mm_s, params.backlash_mm, params.load, start_mm,
            params.stall_at_mm >= 0 ? ", obstacle" : "");

    /* Real-time pacing: simulated cycles against the monotonic clock. */
    uint64_t wall0 = now_ns();
    avr_cycle_count_t cycle0 = avr->cycle;
    unsigned long resets = 0;
    int state = cpu_Running;
    pid_t parent = getppid();
    unsigned loops = 0;
    while (!stop_requested) {
        /* An orphaned harness (its test or CLI died without stopping it) would spin forever: end it. */
        if (++loops % 1024 == 0 && getppid() != parent) {
            fprintf(stderr, "rig_simavr: parent process gone: stopping\n");
            break;
        }
        for (int k = 0; k < 2000 && state != cpu_Done && state != cpu_Crashed; k++)
            state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "rig_simavr: firmware stopped (state %d): resetting\n", state);
            reset_requested = 1;
        }
        if (reset_requested) {
            reset_requested = 0;
            resets++;
            avr_reset(avr); /* also clears the cycle timers: re-arm the plant */
            reset_cycle = avr->cycle;
            avr->vcc = avr->avcc = avr->aref = 5000;
            avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
            avr_cycle_timer_register_usec(avr, PLANT_PERIOD_US, plant_tick, NULL);
            write_adc();
            uart_xoff = 0;
            state = cpu_Running;
            wall0 = now_ns();
            cycle0 = avr->cycle;
        }
        pump_io();
        uint64_t sim_ns = (uint64_t)((avr->cycle - cycle0) * (1e9 / avr->frequency));
        uint64_t wall_ns = now_ns() - wall0;
        if (sim_ns > wall_ns + 1000000ull) {
            struct timespec ts = {0, (long)(sim_ns - wall_ns)};
            nanosleep(&ts, NULL);
        } else if (wall_ns > sim_ns + 50000000ull) {
            wall0 = now_ns() - sim_ns; /* host too slow: run behind rather than sprint to catch up */
        }
    }
    fprintf(stderr, "rig_simavr: stopped: %lu bytes in, %lu out, %lu dropped, %lu resets, rod at %.3f mm\n",
            bytes_to_avr, bytes_from_avr, bytes_dropped, resets, plant.rod_mm);
    if (log_file)
        fclose(log_file);
    if (led_log)
        fclose(led_log);
    if (truth_fd >= 0)
        close(truth_fd);
    close(slave);
    close(pty_master);
    return 0;
}
