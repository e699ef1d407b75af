/*
 * adc_sim: the ADC board's real firmware (build/adc_firmware.elf) in simavr, on a pty.
 *
 * UART0 is served on a pseudo-terminal that the host driver opens as it would /dev/ttyACM0;
 * A0/A1 are driven in millivolts by a script (--script FILE) and/or by lines on stdin
 * (--stdin-control), in one small language:
 *
 *     [T_S] set CH MV              channel CH at MV millivolts (T_S: simulated seconds)
 *     [T_S] ramp CH FROM TO DUR_S  linear ramp over DUR_S simulated seconds
 *     [T_S] rail CH low|high       0 mV or the 5 V reference
 *     [T_S] hold CH MV             like set, and later set/ramp/rail of CH are ignored
 *     [T_S] stall | resume         freeze / thaw the CPU (a hung board)
 *     [T_S] garbage N              N random bytes to the host now (line noise)
 *     quit
 *
 * A line without T_S applies at once. The simulated clock is throttled to wall time (the
 * host's timeouts are wall time); when the machine is too slow the simulation runs behind
 * and the board's own clock (micros() in DATA frames) still tells the truth.
 *
 * Like the Uno's USB-serial bridge, the harness never pushes back on the UART: bytes a host
 * does not read are dropped once the pty buffer is full, and counted.
 *
 * Stops on SIGTERM/SIGINT, on EOF of stdin with --stdin-control, and when its parent dies.
 * The first stdout line is JSON naming the port; the last stderr line is JSON statistics.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>

#define N_CH 2
#define VREF_MV 5000           /* the Uno's AVCC, which analogRead() uses as reference */
#define SLICE_CYCLES 16000ULL  /* 1 ms at 16 MHz: how often I/O and the clock are served */
#define RX_CAP 4096
#define TX_CAP 512             /* about the bridge's buffering; beyond it bytes are dropped */
#define MAX_EVENTS 4096
#define MAX_AHEAD_LAG_S 0.25   /* running behind by more than this: stop trying to catch up */
#define FAULT_MIN_AFTER_S 0.005 /* a fault "at START" strikes once START's ACK is out, as on the twin */

static volatile sig_atomic_t g_stop = 0;
static void on_signal(int sig) { (void)sig; g_stop = 1; }

static void die(const char *fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  fputs("error: adc_sim: ", stderr);
  vfprintf(stderr, fmt, ap);
  fputc('\n', stderr);
  va_end(ap);
  exit(2);
}

/* ---- random numbers for the line faults (xorshift64*, seeded) ----------------------- */
static uint64_t g_rng = 0x9E3779B97F4A7C15ULL;
static uint64_t rnd(void) {
  g_rng ^= g_rng >> 12; g_rng ^= g_rng << 25; g_rng ^= g_rng >> 27;
  return g_rng * 2685821657736338717ULL;
}
static double rnd01(void) { return (double)(rnd() >> 11) / 9007199254740992.0; }

/* ---- state ---------------------------------------------------------------------------- */
static avr_t *avr;
static avr_irq_t *uart_in, *adc_irq[N_CH];
static int master_fd = -1, slave_fd = -1;
static int uart_xon = 1;
static uint8_t rx_buf[RX_CAP];
static size_t rx_len = 0;
static uint8_t tx_buf[TX_CAP];
static size_t tx_len = 0;
static FILE *trace;

static struct {
  unsigned long long rx_bytes, tx_bytes, tx_dropped, garbage_bytes, crc_flips, lag_resets;
} stats;

typedef struct {
  int mode;             /* 0 fixed, 1 ramp */
  double mv, from, to, t0, dur;
  int held;
  int sent;             /* last value raised on the IRQ, -1 = none */
} channel_t;
static channel_t ch[N_CH];

static int stalled = 0, mute = 0, disconnected = 0;
static double garbage_p = 0.0, crc_p = 0.0;
static double stall_after = -1.0, disconnect_after = -1.0;
static double first_start_s = -1.0;  /* simulated time of the first START command seen */

static double sim_s(void) { return (double)avr->cycle / (double)avr->frequency; }

/* ---- voltages --------------------------------------------------------------------------- */
static double clamp_mv(double v) { return v < 0 ? 0 : (v > VREF_MV ? VREF_MV : v); }

static void push_voltages(void) {
  double t = sim_s();
  for (int i = 0; i < N_CH; i++) {
    channel_t *c = &ch[i];
    double v = c->mv;
    if (c->mode == 1) {
      double k = c->dur > 0 ? (t - c->t0) / c->dur : 1.0;
      if (k >= 1.0) { c->mode = 0; c->mv = c->to; k = 1.0; }
      v = c->from + (c->to - c->from) * (k < 0 ? 0 : k);
    }
    int mv = (int)(clamp_mv(v) + 0.5);
    if (mv != c->sent) {
      avr_raise_irq(adc_irq[i], (uint32_t)mv);
      c->sent = mv;
    }
  }
}

/* ---- the control language ------------------------------------------------------------- */
typedef struct { double t; char line[120]; int order; } event_t;
static event_t events[MAX_EVENTS];
static int n_events = 0, next_event = 0;

static void send_garbage(int n);

static int parse_channel(const char *s, int *out) {
  char *end;
  long v = strtol(s, &end, 10);
  if (*end || v < 0 || v >= N_CH) return -1;
  *out = (int)v;
  return 0;
}

/* Checks one command (without a time) and, unless dry, applies it; -1 for a malformed line. */
static int apply_cmd(const char *line, int dry) {
  char cmd[16] = "", a[32] = "", b[32] = "", c[32] = "", d[32] = "";
  int n = sscanf(line, "%15s %31s %31s %31s %31s", cmd, a, b, c, d);
  if (n <= 0 || cmd[0] == '#') return 0;
  int k = 0;
  int is_set = !strcmp(cmd, "set") || !strcmp(cmd, "hold");
  if (is_set) {
    if (n != 3 || parse_channel(a, &k)) return -1;
  } else if (!strcmp(cmd, "rail")) {
    if (n != 3 || parse_channel(a, &k) || (strcmp(b, "low") && strcmp(b, "high"))) return -1;
  } else if (!strcmp(cmd, "ramp")) {
    if (n != 5 || parse_channel(a, &k)) return -1;
  } else if (!((!strcmp(cmd, "stall") && n == 1) || (!strcmp(cmd, "resume") && n == 1) ||
               (!strcmp(cmd, "garbage") && n == 2) || (!strcmp(cmd, "quit") && n == 1))) {
    return -1;
  }
  if (dry) return 0;
  if (is_set) {
    if (ch[k].held) return 0;
    ch[k].mode = 0; ch[k].mv = atof(b);
    ch[k].held = !strcmp(cmd, "hold");
  } else if (!strcmp(cmd, "rail")) {
    if (ch[k].held) return 0;
    ch[k].mode = 0; ch[k].mv = !strcmp(b, "high") ? VREF_MV : 0;
  } else if (!strcmp(cmd, "ramp")) {
    if (ch[k].held) return 0;
    ch[k].mode = 1; ch[k].from = atof(b); ch[k].to = atof(c); ch[k].dur = atof(d); ch[k].t0 = sim_s();
    ch[k].mv = ch[k].from;
  } else if (!strcmp(cmd, "stall")) {
    stalled = 1;
  } else if (!strcmp(cmd, "resume")) {
    stalled = 0;
  } else if (!strcmp(cmd, "garbage")) {
    send_garbage(atoi(a));
  } else if (!strcmp(cmd, "quit")) {
    g_stop = 1;
  }
  push_voltages();
  return 0;
}

static int apply(const char *line) { return apply_cmd(line, 0); }

/* A line with a leading number is scheduled at that simulated time, others apply now. */
static int control_line(char *line, int from_script) {
  char *p = line;
  while (*p == ' ' || *p == '\t') p++;
  p[strcspn(p, "\r\n")] = 0;
  if (!*p || *p == '#') return 0;
  char *end;
  double t = strtod(p, &end);
  if (end != p && (*end == ' ' || *end == '\t')) {
    if (n_events >= MAX_EVENTS || apply_cmd(end + 1, 1)) return -1;
    event_t *e = &events[n_events];
    e->t = t; e->order = n_events;
    snprintf(e->line, sizeof e->line, "%s", end + 1);
    n_events++;
    return 0;
  }
  (void)from_script;  /* untimed script lines apply before the firmware starts */
  return apply(p);
}

static int event_cmp(const void *x, const void *y) {
  const event_t *a = x, *b = y;
  if (a->t != b->t) return a->t < b->t ? -1 : 1;
  return a->order - b->order;
}

static void run_due_events(void) {
  double t = sim_s();
  while (next_event < n_events && events[next_event].t <= t) {
    if (apply(events[next_event].line))
      fprintf(stderr, "warning: adc_sim: ignored malformed line %s\n", events[next_event].line);
    next_event++;
  }
}

/* ---- the line to the host ------------------------------------------------------------- */
static void flush_tx(void) {
  if (!tx_len || master_fd < 0) return;
  ssize_t n = write(master_fd, tx_buf, tx_len);
  if (n > 0) {
    memmove(tx_buf, tx_buf + n, tx_len - (size_t)n);
    tx_len -= (size_t)n;
  }
}

static void host_put(uint8_t b) {
  if (disconnected) return;
  if (tx_len == TX_CAP) flush_tx();
  if (tx_len == TX_CAP) { stats.tx_dropped++; return; }
  tx_buf[tx_len++] = b;
}

static void send_garbage(int n) {
  for (int i = 0; i < n; i++) host_put((uint8_t)rnd());
  stats.garbage_bytes += (unsigned long long)(n > 0 ? n : 0);
}

/* Packet boundaries of the board's output, so line faults hit frames as the twin's do. */
static struct { int pos, total, flip_at; uint8_t type; } txp = {0, 0, -1, 0};

static void on_uart_tx(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)param;
  uint8_t b = (uint8_t)value;
  stats.tx_bytes++;
  if (trace) fprintf(trace, "%llu T %02x\n", (unsigned long long)avr->cycle, b);
  if (txp.total == 0 && txp.pos == 0 && b == 0xA5) {
    txp.pos = 0; txp.total = -1; txp.flip_at = -1;  /* a packet starts; length after LEN */
    if (garbage_p > 0 && rnd01() < garbage_p) send_garbage(1 + (int)(rnd() % 32));
  }
  if (txp.total != 0) {
    if (txp.pos == 2) txp.type = b;
    if (txp.pos == 3) {
      txp.total = 4 + b + 2;
      if (txp.type == 0x80 && crc_p > 0 && rnd01() < crc_p)
        txp.flip_at = 4 + (int)(rnd() % (unsigned)(b + 2));
    }
    if (txp.pos == txp.flip_at) { b ^= (uint8_t)(1u << (rnd() % 8)); stats.crc_flips++; }
    txp.pos++;
    if (txp.total > 0 && txp.pos >= txp.total) { txp.pos = 0; txp.total = 0; }
  }
  host_put(b);
}

static void on_uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param; uart_xon = 1;
}
static void on_uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq; (void)value; (void)param; uart_xon = 0;
}

static const uint8_t START_PACKET[6] = {0xA5, 0x5A, 0x02, 0x00, 0x6D, 0x7B};
static int start_match = 0;

static void pump_rx(void) {
  size_t i = 0;
  while (i < rx_len && uart_xon) {
    uint8_t b = rx_buf[i++];
    stats.rx_bytes++;
    if (trace) fprintf(trace, "%llu R %02x\n", (unsigned long long)avr->cycle, b);
    start_match = (b == START_PACKET[start_match]) ? start_match + 1 : (b == START_PACKET[0]);
    if (start_match == 6) {
      start_match = 0;
      if (first_start_s < 0) first_start_s = sim_s();
    }
    avr_raise_irq(uart_in, b);
  }
  memmove(rx_buf, rx_buf + i, rx_len - i);
  rx_len -= i;
}

static void read_host(void) {
  if (master_fd < 0) return;
  for (;;) {
    if (rx_len == RX_CAP) return;
    ssize_t n = read(master_fd, rx_buf + rx_len, RX_CAP - rx_len);
    if (n <= 0) return;  /* EAGAIN, or EIO while no client has the port open */
    if (stalled || mute) continue;  /* a hung board: bytes go nowhere */
    rx_len += (size_t)n;
  }
}

static void open_pty(void) {
  master_fd = posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
  if (master_fd < 0 || grantpt(master_fd) || unlockpt(master_fd)) die("cannot open a pty: %s", strerror(errno));
  const char *name = ptsname(master_fd);
  if (!name) die("ptsname: %s", strerror(errno));
  /* Held open so that a host closing and reopening the port does not hang it up. */
  slave_fd = open(name, O_RDWR | O_NOCTTY);
  if (slave_fd < 0) die("cannot open %s: %s", name, strerror(errno));
  struct termios t;
  tcgetattr(slave_fd, &t);
  cfmakeraw(&t);  /* a serial line, not a terminal: no echo, no CR/LF translation */
  tcsetattr(slave_fd, TCSANOW, &t);
}

static void close_pty(void) {
  if (master_fd >= 0) close(master_fd);
  if (slave_fd >= 0) close(slave_fd);
  master_fd = slave_fd = -1;
}

/* simavr logs "Loaded N bytes" to stdout, where the port line must come first. */
static void quiet_logger(avr_t *a, const int level, const char *fmt, va_list ap) {
  (void)a;
  if (level > LOG_WARNING) return;
  fputs("adc_sim: ", stderr);
  vfprintf(stderr, fmt, ap);
}

static double mono_s(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void usage(void) {
  fputs("usage: adc_sim [--elf PATH] [--script FILE] [--stdin-control] [--set CH=MV]...\n"
        "               [--no-throttle] [--duration S] [--parent-pid PID] [--trace FILE]\n"
        "               [--garbage P] [--crc P] [--stall-after S] [--disconnect-after S] [--mute]\n"
        "               [--seed N]\n"
        "Runs the ADC firmware in simavr with UART0 on a pty; see the head of adc_sim.c.\n", stderr);
  exit(2);
}

int main(int argc, char **argv) {
  const char *elf = "build/adc_firmware.elf", *script = NULL, *trace_path = NULL;
  int stdin_control = 0, throttle = 1;
  long parent_pid = -1;
  double duration = -1;
  for (int i = 0; i < N_CH; i++) ch[i] = (channel_t){0, VREF_MV / 2.0, 0, 0, 0, 0, 0, -1};
  for (int i = 1; i < argc; i++) {
    const char *a = argv[i];
#define NEXT() (i + 1 < argc ? argv[++i] : (usage(), ""))
    if (!strcmp(a, "--elf")) elf = NEXT();
    else if (!strcmp(a, "--script")) script = NEXT();
    else if (!strcmp(a, "--stdin-control")) stdin_control = 1;
    else if (!strcmp(a, "--no-throttle")) throttle = 0;
    else if (!strcmp(a, "--duration")) duration = atof(NEXT());
    else if (!strcmp(a, "--parent-pid")) parent_pid = atol(NEXT());
    else if (!strcmp(a, "--trace")) trace_path = NEXT();
    else if (!strcmp(a, "--garbage")) garbage_p = atof(NEXT());
    else if (!strcmp(a, "--crc")) crc_p = atof(NEXT());
    else if (!strcmp(a, "--stall-after")) stall_after = atof(NEXT());
    else if (!strcmp(a, "--disconnect-after")) disconnect_after = atof(NEXT());
    else if (!strcmp(a, "--mute")) mute = 1;
    else if (!strcmp(a, "--seed")) g_rng = (uint64_t)strtoull(NEXT(), NULL, 0) * 2654435761ULL + 1;
    else if (!strcmp(a, "--set")) {
      int k; char buf[64]; snprintf(buf, sizeof buf, "%s", NEXT());
      char *eq = strchr(buf, '=');
      if (!eq) usage();
      *eq = 0;
      if (parse_channel(buf, &k)) usage();
      ch[k].mv = atof(eq + 1);
    } else usage();
  }

  prctl(PR_SET_PDEATHSIG, SIGTERM);
  if (parent_pid > 0 && getppid() != parent_pid) return 0;  /* the parent is already gone */
  struct sigaction sa = {0};
  sa.sa_handler = on_signal;
  sigaction(SIGTERM, &sa, NULL);
  sigaction(SIGINT, &sa, NULL);
  signal(SIGPIPE, SIG_IGN);

  avr_global_logger_set(quiet_logger);
  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (access(elf, R_OK)) die("no firmware %s: build it with 'make -C firmware_notes/adc_firmware'", elf);
  if (elf_read_firmware(elf, &fw)) die("cannot read the ELF %s", elf);
  strcpy(fw.mmcu, "atmega328p");
  fw.frequency = 16000000;
  avr = avr_make_mcu_by_name(fw.mmcu);
  if (!avr) die("simavr has no %s core", fw.mmcu);
  avr_init(avr);
  avr->log = LOG_ERROR;
  avr_load_firmware(avr, &fw);
  avr->frequency = fw.frequency;
  avr->vcc = avr->avcc = avr->aref = VREF_MV;

  uint32_t flags = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
  flags &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);  /* no console echo, no host sleeps */
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
  uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_uart_tx, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), on_uart_xon, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), on_uart_xoff, NULL);
  for (int i = 0; i < N_CH; i++) adc_irq[i] = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + i);

  if (script) {
    FILE *f = fopen(script, "r");
    if (!f) die("cannot open the script %s: %s", script, strerror(errno));
    char line[160];
    int lineno = 0;
    while (fgets(line, sizeof line, f)) {
      lineno++;
      if (control_line(line, 1)) die("%s:%d: malformed line (see the head of adc_sim.c)", script, lineno);
    }
    fclose(f);
  }
  qsort(events, (size_t)n_events, sizeof events[0], event_cmp);
  push_voltages();
  if (trace_path && !(trace = fopen(trace_path, "w"))) die("cannot write %s: %s", trace_path, strerror(errno));

  open_pty();
  printf("{\"port\": \"%s\", \"mcu\": \"%s\", \"f_cpu_hz\": %u, \"vref_mv\": %d}\n",
         ptsname(master_fd), fw.mmcu, avr->frequency, VREF_MV);
  fflush(stdout);
  if (stdin_control) fcntl(0, F_SETFL, fcntl(0, F_GETFL) | O_NONBLOCK);

  char ctl[4096];
  size_t ctl_len = 0;
  double wall0 = mono_s(), sim_offset = 0.0;  /* sim time frozen while stalled is excluded */
  double frozen_since = -1;
  int rc = 0;
  while (!g_stop) {
    int running = !(stalled || mute || disconnected);
    if (running) {
      if (frozen_since >= 0) { sim_offset += mono_s() - frozen_since; frozen_since = -1; }
      avr_cycle_count_t target = avr->cycle + SLICE_CYCLES;
      while (avr->cycle < target) {
        int st = avr_run(avr);
        if (st == cpu_Done || st == cpu_Crashed) {
          fprintf(stderr, "error: adc_sim: the firmware %s at %.6f s (pc 0x%04x)\n",
                  st == cpu_Done ? "stopped" : "crashed", sim_s(), avr->pc);
          g_stop = 1; rc = 1;
          break;
        }
      }
    } else if (frozen_since < 0) {
      frozen_since = mono_s();
    }
    double t = sim_s();
    if (first_start_s >= 0 && !stalled && stall_after >= 0 &&
        t - first_start_s >= (stall_after > FAULT_MIN_AFTER_S ? stall_after : FAULT_MIN_AFTER_S)) {
      stalled = 1; stall_after = -1; rx_len = 0;
    }
    if (first_start_s >= 0 && !disconnected && disconnect_after >= 0 &&
        t - first_start_s >= (disconnect_after > FAULT_MIN_AFTER_S ? disconnect_after : FAULT_MIN_AFTER_S)) {
      disconnected = 1; tx_len = 0; close_pty();
    }
    run_due_events();
    push_voltages();
    flush_tx();

    double wait = 0;
    if (!running) wait = 0.01;
    else if (throttle) {
      double ahead = t - (mono_s() - wall0 - sim_offset);
      if (ahead < -MAX_AHEAD_LAG_S) { wall0 += -ahead; stats.lag_resets++; }  /* too slow: give up that lag */
      else if (ahead > 0) wait = ahead;
    }
    struct pollfd fds[2];
    int nfds = 0;
    if (master_fd >= 0) fds[nfds++] = (struct pollfd){master_fd, POLLIN, 0};
    if (stdin_control) fds[nfds++] = (struct pollfd){0, POLLIN, 0};
    struct timespec ts = {(time_t)wait, (long)((wait - (double)(time_t)wait) * 1e9)};
    if (nfds) ppoll(fds, (nfds_t)nfds, &ts, NULL);
    else nanosleep(&ts, NULL);

    read_host();
    if (running) pump_rx();
    if (stdin_control) {
      for (;;) {
        ssize_t n = read(0, ctl + ctl_len, sizeof ctl - 1 - ctl_len);
        if (n == 0) { g_stop = 1; break; }  /* the controlling process is gone */
        if (n < 0) break;
        ctl_len += (size_t)n;
        ctl[ctl_len] = 0;
        char *nl;
        while ((nl = strchr(ctl, '\n'))) {
          *nl = 0;
          if (control_line(ctl, 0)) fprintf(stderr, "warning: adc_sim: ignored malformed control line %s\n", ctl);
          size_t used = (size_t)(nl - ctl) + 1;
          memmove(ctl, ctl + used, ctl_len - used + 1);
          ctl_len -= used;
        }
        if (ctl_len == sizeof ctl - 1) ctl_len = 0;  /* a line longer than any command */
      }
      if (n_events > next_event) qsort(events + next_event, (size_t)(n_events - next_event), sizeof events[0], event_cmp);
    }
    if (parent_pid > 0 && getppid() != parent_pid) g_stop = 1;
    if (duration >= 0 && sim_s() >= duration) g_stop = 1;
  }
  double wall = mono_s() - wall0;
  if (trace) fclose(trace);
  close_pty();
  fprintf(stderr,
          "{\"sim_s\": %.6f, \"cycles\": %llu, \"wall_s\": %.3f, \"rx_bytes\": %llu, \"tx_bytes\": %llu, "
          "\"tx_dropped_bytes\": %llu, \"garbage_bytes\": %llu, \"crc_flips\": %llu, \"lag_resets\": %llu}\n",
          sim_s(), (unsigned long long)avr->cycle, wall, stats.rx_bytes, stats.tx_bytes, stats.tx_dropped,
          stats.garbage_bytes, stats.crc_flips, stats.lag_resets);
  avr_terminate(avr);
  return rc;
}
