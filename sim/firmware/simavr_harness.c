// simavr harness: runs the real firmware ELF on a simulated ATmega328P with six emulated HX711s and
// analog inputs, captures every UART byte exactly and injects host bytes.
//
// Two modes:
//   file: --seconds S --out FILE     run S simulated seconds, write the device's byte stream to FILE
//   pty:  --pty LINK                 bridge the UART to a pseudo-terminal (LINK: a symlink to it),
//                                    paced to real time, until SIGINT/SIGTERM or --seconds; with --out
//                                    FILE too, every byte the board sent, flushed as it goes (what
//                                    went out while no program had the port open, e.g. after a flash)
// Options:
//   --rate HZ            HX711 output rate (10 or 80; default 80)
//   --values FILE        lines of six integers, one line per conversion (cycled); default: a hash
//   --readout-log FILE   every value the chips shifted out: "time_us chip value"
//   --conversion-log FILE  every conversion: "time_us chip index value" (the value it should have)
//   --spread F0,..,F5    chip c runs at rate × (1 + Fc) (its own oscillator; default all 0)
//   --phase US0,..,US5   chip c's first conversion at USc microseconds (default staggered)
//   --eeprom FILE        EEPROM image, loaded if present and saved at exit (power-off persistence)
//   --inject T:HEX       send bytes to the firmware at simulated time T s (repeatable)
//   --reset-at T         external reset at T s (EEPROM survives, as on the chip)
//   --hang-at T          the firmware hangs at T s (a loop that never returns): only its watchdog resets it
//   --dead C:T           chip C stops answering (DOUT stuck high) at T s (repeatable)
//   --alive C:T          chip C reconnects at T s (a power-up: 4 periods of settling)
//   --stuck-low C:T      chip C's DOUT is shorted low at T s;  --release C:T  released at T s
//   --adc MV,MV,..       millivolts on A0..A5 (default 2500 each)
//   --stats FILE         JSON: PD_SCK high time, pulses, power-downs, per-chip counters
//   --bootloader HEX     an Intel HEX bootloader (e.g. Debian's optiboot_atmega328.hex) in the boot
//                        section, started at reset (BOOTRST), as on an Uno
//   --reset-on-open      (pty) reset the board whenever a program opens the port, as an Uno's DTR line
//                        does through its 100 nF capacitor (avrdude then finds the bootloader listening)
//   --control            read commands from stdin: "V v0 .. v5" chip values, "A mv0 .. mv5" analog
//                        inputs, "DEAD c", "ALIVE c", "STUCK c", "RELEASE c", "RESET"
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_eeprom.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_time.h>

#include "hx711_model.h"

#define MAX_EVENTS 64
#define EEPROM_BYTES 1024

typedef enum { EV_INJECT, EV_RESET, EV_DEAD, EV_ALIVE, EV_STUCK, EV_RELEASE, EV_HANG } event_kind_t;
typedef struct {
    double at_s;
    event_kind_t kind;
    int chip;
    uint8_t bytes[2048];
    int length;
    int done;
} event_t;

static avr_t* avr;
static hx711_bank_t bank;
static FILE* out_file;
static int pty_master = -1;
static uint16_t lowest_sp = 0xFFFF;  // the deepest the stack went (SP after every instruction, interrupts included)
static int reset_on_open;  // --reset-on-open: the harness keeps no slave open, and a new open resets the board
static int port_open;      // a program has the pty's slave side open (the master sees no hang-up)
static volatile sig_atomic_t stop_requested;
static event_t events[MAX_EVENTS];
static int event_count;
static uint8_t rx_queue[1 << 16];
static size_t rx_head, rx_tail;  // bytes waiting to enter the AVR's UART
static int uart_xon = 1;
static uint64_t uart_bytes;
static int32_t (*value_table)[HX711_CHIPS];
static size_t value_rows;
static int32_t control_values[HX711_CHIPS];
static int control_mode;
static avr_cycle_count_t cycle_base;  // simulated cycles before the last reset

static double sim_seconds(void) { return (double)(cycle_base + avr->cycle) / avr->frequency; }

static void on_signal(int sig) {
    (void)sig;
    stop_requested = 1;
}

static int32_t chip_value(int chip, uint64_t conversion, void* param) {
    (void)param;
    if (control_mode) return control_values[chip];
    if (value_rows) return value_table[conversion % value_rows][chip];
    uint64_t h = (conversion + 1) * 0x9E3779B97F4A7C15ULL ^ (uint64_t)(chip + 1) * 0xC2B2AE3D27D4EB4FULL;
    h ^= h >> 29;
    h *= 0xBF58476D1CE4E5B9ULL;
    h ^= h >> 32;
    int32_t v = (int32_t)(h & 0xFFFFFF);
    return (v & 0x800000) ? v - 0x1000000 : v;
}

static void uart_output(avr_irq_t* irq, uint32_t value, void* param) {
    (void)irq;
    (void)param;
    uint8_t byte = (uint8_t)value;
    uart_bytes++;
    if (out_file) fputc(byte, out_file);
    if (pty_master >= 0) {
        ssize_t n = write(pty_master, &byte, 1);
        (void)n;  // nobody has the port open: the byte is lost, as on a real line
    }
}

static void uart_xon_hook(avr_irq_t* irq, uint32_t value, void* param) {
    (void)irq, (void)value, (void)param;
    uart_xon = 1;
}

static void uart_xoff_hook(avr_irq_t* irq, uint32_t value, void* param) {
    (void)irq, (void)value, (void)param;
    uart_xon = 0;
}

static void queue_input(const uint8_t* bytes, size_t n) {
    for (size_t i = 0; i < n; ++i) {
        rx_queue[rx_tail] = bytes[i];
        rx_tail = (rx_tail + 1) % sizeof rx_queue;
    }
}

static avr_cycle_count_t next_input_at;

// The ATmega328P's USART keeps two received characters; one that completes while both are unread is lost
// (DOR). simavr's model buffers 64, which would let a program that does not read (a bootloader blinking its
// LED while avrdude sends) see every byte late instead of losing them, as the chip does.
#define UART_RX_BUFFER 2
static avr_uart_t* uart0;
static unsigned long long uart_overruns;

static void find_uart(void) {
    for (avr_io_t* io = avr->io_port; io; io = io->next) {
        if (io->kind && strcmp(io->kind, "uart") == 0 && ((avr_uart_t*)io)->name == '0') uart0 = (avr_uart_t*)io;
    }
}

static unsigned uart_unread(void) {
    if (!uart0) return 0;
    return ((unsigned)uart0->input.write + uart_fifo_fifo_size - uart0->input.read) & (uart_fifo_fifo_size - 1);
}

static void feed_uart(void) {
    // One byte per character time (10 bits at 250000 baud), as a real line delivers them.
    if (rx_head == rx_tail || avr->cycle < next_input_at) return;
    if (!uart_xon || uart_unread() >= UART_RX_BUFFER) {
        uart_overruns++;  // it arrived on the line and was lost
    } else {
        avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT), rx_queue[rx_head]);
    }
    rx_head = (rx_head + 1) % sizeof rx_queue;
    // simavr hands the CPU one byte per its own character time (11 bits): feed no faster, so that what waits
    // in its model is what the chip would hold
    avr_cycle_count_t gap = avr_usec_to_cycles(avr, 40);
    if (uart0 && uart0->cycles_per_byte > gap) gap = uart0->cycles_per_byte;
    next_input_at = avr->cycle + gap;
}

static void set_adc(const int* mv) {
    for (int i = 0; i < 6; ++i) avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + i), mv[i]);
}

static uint8_t eeprom[EEPROM_BYTES];

static void eeprom_io(int set) {
    avr_eeprom_desc_t desc = {.ee = eeprom, .offset = 0, .size = EEPROM_BYTES};
    avr_ioctl(avr, set ? AVR_IOCTL_EEPROM_SET : AVR_IOCTL_EEPROM_GET, &desc);
    if (!set) memcpy(eeprom, desc.ee, EEPROM_BYTES);
}

static int adc_mv[6] = {2500, 2500, 2500, 2500, 2500, 2500};

#define MCUSR_ADDR 0x54  // data-space address of MCUSR on the ATmega328P
#define MCUSR_EXTRF 0x02

// Any reset, ours or simavr's own (the watchdog: a bootloader's timeout, or the firmware's), clears the
// cycle timers the HX711 model runs on; the main loop restarts them once the reset is complete.
static void (*core_reset)(avr_t*);
static int reset_seen;
static void on_core_reset(avr_t* a) {
    if (core_reset) core_reset(a);
    reset_seen = 1;
}

static void do_reset(void) {
    eeprom_io(0);  // an external reset keeps the EEPROM (and SRAM): carry them across simavr's reset
    static uint8_t sram[2048];
    size_t sram_bytes = avr->ramend + 1 - 0x100;
    memcpy(sram, avr->data + 0x100, sram_bytes);
    avr_reset(avr);  // on_core_reset(): the main loop restarts the chips
    memcpy(avr->data + 0x100, sram, sram_bytes);
    avr->data[MCUSR_ADDR] = MCUSR_EXTRF;  // the reset pin
    eeprom_io(1);
    hx711_restart(&bank);
    set_adc(adc_mv);
    uart_xon = 1;
}

// A firmware that hangs (a loop that never returns, interrupts still on), as a bug would: the CPU jumps to a
// `rjmp .` written into unused flash (HANG_ADDRESS, below Optiboot and far past the sketch); only the
// watchdog gets it out.
#define HANG_ADDRESS 0x7000
static void hang(void) {
    avr->flash[HANG_ADDRESS] = 0xFF, avr->flash[HANG_ADDRESS + 1] = 0xCF;  // rjmp .-2 (0xCFFF, little-endian)
    avr->pc = HANG_ADDRESS;
}

static void run_events(void) {
    double now = sim_seconds();
    for (int i = 0; i < event_count; ++i) {
        event_t* e = &events[i];
        if (e->done || now < e->at_s) continue;
        e->done = 1;
        if (e->kind == EV_INJECT) queue_input(e->bytes, e->length);
        if (e->kind == EV_RESET) do_reset();
        if (e->kind == EV_HANG) hang();
        if (e->kind == EV_DEAD || e->kind == EV_ALIVE) hx711_set_dead(&bank, e->chip, e->kind == EV_DEAD);
        if (e->kind == EV_STUCK || e->kind == EV_RELEASE) hx711_set_stuck_low(&bank, e->chip, e->kind == EV_STUCK);
    }
}

static void control_line(char* line) {
    int c;
    if (line[0] == 'V') {
        sscanf(line + 1, "%d %d %d %d %d %d", &control_values[0], &control_values[1], &control_values[2],
               &control_values[3], &control_values[4], &control_values[5]);
    } else if (line[0] == 'A') {
        sscanf(line + 1, "%d %d %d %d %d %d", &adc_mv[0], &adc_mv[1], &adc_mv[2], &adc_mv[3], &adc_mv[4], &adc_mv[5]);
        set_adc(adc_mv);
    } else if (sscanf(line, "DEAD %d", &c) == 1 && c >= 0 && c < HX711_CHIPS) {
        hx711_set_dead(&bank, c, 1);
    } else if (sscanf(line, "ALIVE %d", &c) == 1 && c >= 0 && c < HX711_CHIPS) {
        hx711_set_dead(&bank, c, 0);
    } else if (sscanf(line, "STUCK %d", &c) == 1 && c >= 0 && c < HX711_CHIPS) {
        hx711_set_stuck_low(&bank, c, 1);
    } else if (sscanf(line, "RELEASE %d", &c) == 1 && c >= 0 && c < HX711_CHIPS) {
        hx711_set_stuck_low(&bank, c, 0);
    } else if (strncmp(line, "RESET", 5) == 0) {
        do_reset();
    }
}

// An Uno's DTR line reaches RESET through a capacitor: the edge as a program opens the port resets the board.
// On a pty the open shows as the master's hang-up (no slave open) clearing.
static void watch_port_open(void) {
    struct pollfd p = {.fd = pty_master, .events = 0};
    if (poll(&p, 1, 0) < 0) return;
    int open_now = !(p.revents & POLLHUP);
    if (open_now && !port_open) do_reset();
    port_open = open_now;
}

static void poll_io(void) {
    uint8_t buf[256];
    if (pty_master >= 0 && reset_on_open) watch_port_open();
    if (pty_master >= 0) {
        ssize_t n = read(pty_master, buf, sizeof buf);
        if (n > 0) queue_input(buf, (size_t)n);
    }
    if (control_mode) {
        static char line[256];
        static size_t used;
        ssize_t n = read(STDIN_FILENO, buf, sizeof buf);
        for (ssize_t i = 0; i < n; ++i) {
            if (buf[i] == '\n' || used == sizeof line - 1) {
                line[used] = 0;
                control_line(line);
                used = 0;
            } else {
                line[used++] = (char)buf[i];
            }
        }
    }
}

static void load_values(const char* path) {
    FILE* f = fopen(path, "r");
    if (!f) {
        perror(path);
        exit(2);
    }
    size_t cap = 1024;
    value_table = malloc(cap * sizeof *value_table);
    int32_t v[HX711_CHIPS];
    while (fscanf(f, "%d %d %d %d %d %d", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5]) == 6) {
        if (value_rows == cap) value_table = realloc(value_table, (cap *= 2) * sizeof *value_table);
        memcpy(value_table[value_rows++], v, sizeof v);
    }
    fclose(f);
}

static int open_pty(const char* link) {
    int master, slave;
    if (openpty(&master, &slave, NULL, NULL, NULL) < 0) {
        perror("openpty");
        exit(2);
    }
    struct termios t;
    tcgetattr(slave, &t);
    cfmakeraw(&t);
    tcsetattr(slave, TCSANOW, &t);
    const char* name = ttyname(slave);
    unlink(link);
    if (symlink(name, link) < 0) {
        perror(link);
        exit(2);
    }
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    printf("pty %s -> %s\n", link, name);
    fflush(stdout);
    // Otherwise the slave stays open so that the master never reports a hang-up; to see a program open the
    // port (--reset-on-open) the harness must not hold it itself.
    if (reset_on_open) close(slave);
    return master;
}

static void write_stats(const char* path) {
    FILE* f = fopen(path, "w");
    if (!f) return;
    fprintf(f, "{\"sim_seconds\": %.6f, \"uart_bytes\": %llu, \"max_sck_high_us\": %.3f, \"pulses\": %llu, "
               "\"powerdowns\": %llu, \"rate_hz\": %.3f, \"lowest_sp\": %u, \"ramend\": %u, \"uart_overruns\": %llu, "
               "\"chips\": [",
            sim_seconds(), (unsigned long long)uart_bytes, hx711_max_high_us(&bank),
            (unsigned long long)bank.pulses, (unsigned long long)bank.powerdowns, bank.rate_hz, lowest_sp,
            (unsigned)avr->ramend, uart_overruns);
    for (int c = 0; c < HX711_CHIPS; ++c) {
        const hx711_chip_t* k = &bank.chip[c];
        fprintf(f,
                "%s{\"conversions\": %llu, \"readouts\": %llu, \"overwritten\": %llu, \"skipped\": %llu, "
                "\"overclocked\": %llu, \"wrong_gain\": %llu, \"busy_edges\": %llu, \"period_us\": %.3f}",
                c ? ", " : "", (unsigned long long)k->conversions, (unsigned long long)k->readouts,
                (unsigned long long)k->overwritten, (unsigned long long)k->skipped, (unsigned long long)k->overclocked,
                (unsigned long long)k->wrong_gain, (unsigned long long)k->busy_edges,
                avr_cycles_to_nsec(avr, k->period) / 1000.0);
    }
    fprintf(f, "]}\n");
    fclose(f);
}

static int parse_list(const char* text, double* out) {
    int n = 0;
    char* end;
    while (n < HX711_CHIPS) {
        out[n++] = strtod(text, &end);
        if (end == text) return -1;
        if (*end != ',') break;
        text = end + 1;
    }
    return n;
}

static void load_bootloader(const char* path) {
    FILE* f = fopen(path, "r");
    if (!f) {
        perror(path);
        exit(2);
    }
    char line[600];
    uint32_t lowest = avr->flashend + 1;
    while (fgets(line, sizeof line, f)) {
        unsigned count, address, type, byte;
        if (line[0] != ':' || sscanf(line + 1, "%2x%4x%2x", &count, &address, &type) != 3) continue;
        if (type != 0) continue;  // data records only (the UART bootloaders have no extended addresses)
        for (unsigned i = 0; i < count && address + i <= avr->flashend; ++i) {
            if (sscanf(line + 9 + 2 * i, "%2x", &byte) == 1) avr->flash[address + i] = (uint8_t)byte;
        }
        if (address < lowest) lowest = address;
    }
    fclose(f);
    avr->reset_pc = lowest;  // BOOTRST: reset starts the bootloader
    avr->pc = lowest;
}

static int parse_hex(const char* hex, uint8_t* out, int max) {
    int n = 0;
    while (hex[0] && hex[1] && n < max) {
        unsigned v;
        if (sscanf(hex, "%2x", &v) != 1) break;
        out[n++] = (uint8_t)v;
        hex += 2;
    }
    return n;
}

int main(int argc, char** argv) {
    const char *elf_path = NULL, *out_path = NULL, *pty_link = NULL, *eeprom_path = NULL, *stats_path = NULL;
    const char *readout_path = NULL, *conversion_path = NULL, *bootloader_path = NULL;
    double seconds = 0, rate = 80, spread[HX711_CHIPS] = {0}, phase[HX711_CHIPS] = {0};
    int have_phase = 0;
    static struct option options[] = {
        {"elf", 1, 0, 'e'},    {"seconds", 1, 0, 's'}, {"out", 1, 0, 'o'},         {"pty", 1, 0, 'p'},
        {"rate", 1, 0, 'r'},   {"values", 1, 0, 'v'},  {"readout-log", 1, 0, 'l'}, {"eeprom", 1, 0, 'E'},
        {"inject", 1, 0, 'i'}, {"reset-at", 1, 0, 'R'}, {"dead", 1, 0, 'd'},       {"adc", 1, 0, 'a'},
        {"stats", 1, 0, 'S'},  {"control", 0, 0, 'c'}, {"conversion-log", 1, 0, 'C'}, {"spread", 1, 0, 'f'},
        {"phase", 1, 0, 'P'},  {"alive", 1, 0, 'A'},   {"stuck-low", 1, 0, 'L'}, {"release", 1, 0, 'u'},
        {"bootloader", 1, 0, 'B'}, {"reset-on-open", 0, 0, 'O'}, {"hang-at", 1, 0, 'H'},
        {0, 0, 0, 0}};
    int opt;
    while ((opt = getopt_long(argc, argv, "", options, NULL)) != -1) {
        event_t* e = &events[event_count];
        char* colon = optarg ? strchr(optarg, ':') : NULL;
        switch (opt) {
            case 'e': elf_path = optarg; break;
            case 's': seconds = atof(optarg); break;
            case 'o': out_path = optarg; break;
            case 'p': pty_link = optarg; break;
            case 'r': rate = atof(optarg); break;
            case 'v': load_values(optarg); break;
            case 'l': readout_path = optarg; break;
            case 'E': eeprom_path = optarg; break;
            case 'S': stats_path = optarg; break;
            case 'c': control_mode = 1; break;
            case 'C': conversion_path = optarg; break;
            case 'B': bootloader_path = optarg; break;
            case 'O': reset_on_open = 1; break;
            case 'f':
                if (parse_list(optarg, spread) != HX711_CHIPS) goto usage;
                break;
            case 'P':
                if (parse_list(optarg, phase) != HX711_CHIPS) goto usage;
                have_phase = 1;
                break;
            case 'a':
                sscanf(optarg, "%d,%d,%d,%d,%d,%d", &adc_mv[0], &adc_mv[1], &adc_mv[2], &adc_mv[3], &adc_mv[4], &adc_mv[5]);
                break;
            case 'i':
                if (!colon || event_count == MAX_EVENTS) goto usage;
                e->at_s = atof(optarg), e->kind = EV_INJECT, e->length = parse_hex(colon + 1, e->bytes, (int)sizeof e->bytes);
                event_count++;
                break;
            case 'R':
            case 'H':
                if (event_count == MAX_EVENTS) goto usage;
                e->at_s = atof(optarg), e->kind = opt == 'R' ? EV_RESET : EV_HANG, event_count++;
                break;
            case 'd':
            case 'A':
            case 'L':
            case 'u':
                if (!colon || event_count == MAX_EVENTS) goto usage;
                e->chip = atoi(optarg), e->at_s = atof(colon + 1), event_count++;
                e->kind = opt == 'd' ? EV_DEAD : opt == 'A' ? EV_ALIVE : opt == 'L' ? EV_STUCK : EV_RELEASE;
                if (e->chip < 0 || e->chip >= HX711_CHIPS) goto usage;
                break;
            default: goto usage;
        }
    }
    if (!elf_path || (!out_path && !pty_link) || (!pty_link && seconds <= 0)) goto usage;

    elf_firmware_t firmware;
    memset(&firmware, 0, sizeof firmware);
    if (elf_read_firmware(elf_path, &firmware) != 0) {
        fprintf(stderr, "cannot read firmware %s\n", elf_path);
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega328p");
    if (!avr) return 2;
    avr_init(avr);
    avr->frequency = 16000000;
    avr->vcc = avr->avcc = avr->aref = 5000;
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &firmware);
    if (bootloader_path) load_bootloader(bootloader_path);

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);  // no console, no real sleep in polling loops
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    find_uart();
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_output, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_hook, NULL);

    if (eeprom_path) {
        FILE* f = fopen(eeprom_path, "rb");
        memset(eeprom, 0xFF, sizeof eeprom);  // erased EEPROM reads 0xFF
        if (f) {
            size_t n = fread(eeprom, 1, sizeof eeprom, f);
            (void)n;
            fclose(f);
        }
        eeprom_io(1);
    }
    FILE* readout = readout_path ? fopen(readout_path, "w") : NULL;
    hx711_init(&bank, avr, rate, spread, have_phase ? phase : NULL, chip_value, NULL);
    core_reset = avr->reset;
    avr->reset = on_core_reset;
    bank.readout_log = readout;
    FILE* conversions = conversion_path ? fopen(conversion_path, "w") : NULL;
    bank.conversion_log = conversions;
    set_adc(adc_mv);
    if (out_path) out_file = fopen(out_path, "wb");
    if (pty_link) pty_master = open_pty(pty_link);
    if (control_mode) fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);

    struct timespec start;
    clock_gettime(CLOCK_MONOTONIC, &start);
    avr_cycle_count_t next_poll = 0, poll_step = avr_usec_to_cycles(avr, 500);
    int state = cpu_Running;
    while (!stop_requested && (seconds <= 0 || sim_seconds() < seconds)) {
        state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) break;
        uint16_t sp = (uint16_t)(avr->data[0x5D] | (avr->data[0x5E] << 8));  // SPL, SPH in data space
        if (sp < lowest_sp && avr->cycle > 64) lowest_sp = sp;  // past the start-up code that sets SP
        if (reset_seen) {  // a reset (ours or the watchdog's) cleared the cycle timers the chips run on
            reset_seen = 0;
            hx711_restart(&bank);
        }
        feed_uart();
        if (avr->cycle >= next_poll || avr->cycle + poll_step < next_poll) {
            next_poll = avr->cycle + poll_step;
            run_events();
            poll_io();
            if (pty_master >= 0 && out_file) fflush(out_file);  // a live log of what the board sent
            if (pty_master >= 0) {  // pace to real time so that the host sees a live device
                struct timespec now;
                clock_gettime(CLOCK_MONOTONIC, &now);
                double wall = (now.tv_sec - start.tv_sec) + (now.tv_nsec - start.tv_nsec) / 1e9;
                double ahead = sim_seconds() - wall;
                if (ahead > 0.002) usleep((useconds_t)(ahead * 1e6));
            }
        }
    }
    if (out_file) fclose(out_file);
    if (readout) fclose(readout);
    if (conversions) fclose(conversions);
    if (eeprom_path) {
        eeprom_io(0);
        FILE* f = fopen(eeprom_path, "wb");
        if (f) {
            fwrite(eeprom, 1, sizeof eeprom, f);
            fclose(f);
        }
    }
    if (stats_path) write_stats(stats_path);
    if (pty_link) unlink(pty_link);
    if (state == cpu_Crashed) {
        fprintf(stderr, "firmware crashed at %.6f s\n", sim_seconds());
        return 3;
    }
    return 0;
usage:
    fprintf(stderr, "usage: %s --elf FW.elf (--seconds S --out FILE | --pty LINK) [options]; see the source header\n",
            argv[0]);
    return 2;
}
