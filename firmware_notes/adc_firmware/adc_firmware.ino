// Reference firmware of the potentiometer ADC board, protocol version 1
// (firmware_notes/adc_protocol.md). Streams the two distal-joint potentiometers of the
// gripper (A0 = theta_2l, A1 = theta_2r) as binary DATA frames at a timer-driven rate.
//
// Boards: SAMD21 (Arduino Zero, MKR family, Nano 33 IoT: 12-bit ADC, 3.3 V) and AVR
// (Uno, Nano: 10-bit ADC, 5 V). The resolution is reported in INFO, so the host adapts.
// CI builds it for the Uno (Makefile beside it) and runs it in simavr (sim/adc_sim.c) against
// the host driver; the Python twin haptic/virtual/adc_board.py must give the same replies.

#include <Arduino.h>

// ---- configuration -----------------------------------------------------------------
static const uint8_t FW_MAJOR = 1, FW_MINOR = 0, FW_PATCH = 0;
static const uint8_t PROTOCOL_VERSION = 1;
static const uint8_t NUM_CHANNELS = 2;
static const uint8_t CHANNEL_PINS[NUM_CHANNELS] = {A0, A1};  // theta_2l, theta_2r
static const uint32_t BAUD = 115200;                          // ignored by native USB CDC
static const uint32_t DEFAULT_RATE_MHZ = 200000UL;            // 200 Hz
static const uint32_t MIN_RATE_MHZ = 1000UL;                  // 1 Hz
static const uint32_t MAX_RATE_MHZ = 1000000UL;               // 1 kHz
static const uint8_t OVERSAMPLE = 4;  // readings averaged per channel: halves the noise

#if defined(ARDUINO_ARCH_SAMD)
static const uint8_t RESOLUTION_BITS = 12;
#define HOST SerialUSB
#else
static const uint8_t RESOLUTION_BITS = 10;
#define HOST Serial
#endif

// ---- protocol constants (one table: adc_protocol.md) ---------------------------------
static const uint8_t SYNC0 = 0xA5, SYNC1 = 0x5A;
static const uint8_t CMD_IDENTIFY = 0x01, CMD_START = 0x02, CMD_STOP = 0x03, CMD_SET_RATE = 0x04;
static const uint8_t MSG_DATA = 0x80, MSG_INFO = 0x81, MSG_ACK = 0x82, MSG_NAK = 0x83;
static const uint8_t ERR_UNKNOWN_COMMAND = 1, ERR_BAD_LENGTH = 2, ERR_RATE_OUT_OF_RANGE = 3;
static const uint8_t MAX_PAYLOAD = 64;
static const uint8_t DATA_LEN = 6 + 2 * NUM_CHANNELS;
static const uint8_t FRAME_SIZE = 4 + DATA_LEN + 2;
static const uint32_t PARSER_TIMEOUT_US = 100000UL;  // a half-received command is abandoned

// ---- state shared with the timer interrupt ------------------------------------------
static volatile uint32_t g_ticks = 0;         // timer ticks since start (wraps, like seq)
static volatile uint32_t g_tick_us = 0;       // micros() at the latest tick
static uint32_t g_sent_ticks = 0;             // ticks already turned into frames (or lost)
static uint16_t g_seq = 0;
static bool g_streaming = false;
static uint32_t g_rate_mhz = DEFAULT_RATE_MHZ;

// ---- CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, check("123456789") = 0x29B1 --------
static uint16_t crc16_update(uint16_t crc, uint8_t byte) {
  crc ^= (uint16_t)byte << 8;
  for (uint8_t i = 0; i < 8; i++) {
    crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

static void put_u16(uint8_t *p, uint16_t v) { p[0] = v & 0xFF; p[1] = v >> 8; }
static void put_u32(uint8_t *p, uint32_t v) {
  p[0] = v & 0xFF; p[1] = (v >> 8) & 0xFF; p[2] = (v >> 16) & 0xFF; p[3] = v >> 24;
}
static uint32_t get_u32(const uint8_t *p) {
  return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

// Builds SYNC|TYPE|LEN|PAYLOAD|CRC into out; returns the packet length.
static uint8_t build_packet(uint8_t *out, uint8_t type, const uint8_t *payload, uint8_t len) {
  out[0] = SYNC0; out[1] = SYNC1; out[2] = type; out[3] = len;
  uint16_t crc = 0xFFFF;
  crc = crc16_update(crc, type);
  crc = crc16_update(crc, len);
  for (uint8_t i = 0; i < len; i++) {
    out[4 + i] = payload[i];
    crc = crc16_update(crc, payload[i]);
  }
  put_u16(out + 4 + len, crc);
  return 4 + len + 2;
}

static void send_packet(uint8_t type, const uint8_t *payload, uint8_t len) {
  uint8_t buf[4 + MAX_PAYLOAD + 2];
  HOST.write(buf, build_packet(buf, type, payload, len));
}

static void send_ack(uint8_t cmd) { send_packet(MSG_ACK, &cmd, 1); }
static void send_nak(uint8_t cmd, uint8_t err) { uint8_t p[2] = {cmd, err}; send_packet(MSG_NAK, p, 2); }

static void send_info() {
  uint8_t p[11];
  p[0] = PROTOCOL_VERSION; p[1] = FW_MAJOR; p[2] = FW_MINOR; p[3] = FW_PATCH;
  p[4] = NUM_CHANNELS; p[5] = RESOLUTION_BITS;
  put_u32(p + 6, g_rate_mhz);
  p[10] = g_streaming ? 1 : 0;
  send_packet(MSG_INFO, p, sizeof p);
}

// ---- the sampling timer --------------------------------------------------------------
// The timer only stamps the tick; the ADC is read in loop(). An ISR that waited for two
// conversions would delay USB and serial interrupts; the timestamp is what must not jitter.

#if defined(ARDUINO_ARCH_SAMD)
static const uint16_t SAMD_PRESCALERS[8] = {1, 2, 4, 8, 16, 64, 256, 1024};

void TC3_Handler() {
  TC3->COUNT16.INTFLAG.reg = TC_INTFLAG_MC0;
  g_tick_us = micros();
  g_ticks++;
}

static void timer_set_rate(uint32_t rate_mhz) {
  // TC3 in match-frequency mode from GCLK0 (48 MHz): pick the smallest prescaler whose
  // period fits 16 bits, for the finest rate resolution.
  uint8_t idx = 0;
  uint64_t top = 0;
  for (idx = 0; idx < 8; idx++) {
    top = (uint64_t)F_CPU * 1000ULL / ((uint64_t)SAMD_PRESCALERS[idx] * rate_mhz);
    if (top <= 65536ULL) break;
  }
  GCLK->CLKCTRL.reg = (uint16_t)(GCLK_CLKCTRL_CLKEN | GCLK_CLKCTRL_GEN_GCLK0 | GCLK_CLKCTRL_ID(GCM_TCC2_TC3));
  while (GCLK->STATUS.bit.SYNCBUSY) {}
  TC3->COUNT16.CTRLA.reg &= ~TC_CTRLA_ENABLE;
  while (TC3->COUNT16.STATUS.bit.SYNCBUSY) {}
  TC3->COUNT16.CTRLA.reg = TC_CTRLA_MODE_COUNT16 | TC_CTRLA_WAVEGEN_MFRQ | TC_CTRLA_PRESCALER(idx);
  while (TC3->COUNT16.STATUS.bit.SYNCBUSY) {}
  TC3->COUNT16.CC[0].reg = (uint16_t)(top - 1);
  while (TC3->COUNT16.STATUS.bit.SYNCBUSY) {}
  TC3->COUNT16.INTENSET.reg = TC_INTENSET_MC0;
  NVIC_EnableIRQ(TC3_IRQn);
  TC3->COUNT16.CTRLA.reg |= TC_CTRLA_ENABLE;
  while (TC3->COUNT16.STATUS.bit.SYNCBUSY) {}
}

static void adc_setup() { analogReadResolution(RESOLUTION_BITS); }

#else  // AVR: Timer1 in CTC mode
static const uint16_t AVR_PRESCALERS[5] = {1, 8, 64, 256, 1024};
static const uint8_t AVR_CS_BITS[5] = {
  _BV(CS10), _BV(CS11), _BV(CS11) | _BV(CS10), _BV(CS12), _BV(CS12) | _BV(CS10)};

ISR(TIMER1_COMPA_vect) {
  g_tick_us = micros();
  g_ticks++;
}

static void timer_set_rate(uint32_t rate_mhz) {
  uint8_t idx = 0;
  uint64_t top = 0;
  for (idx = 0; idx < 5; idx++) {
    top = (uint64_t)F_CPU * 1000ULL / ((uint64_t)AVR_PRESCALERS[idx] * rate_mhz);
    if (top <= 65536ULL) break;
  }
  noInterrupts();
  TCCR1A = 0;
  TCCR1B = _BV(WGM12) | AVR_CS_BITS[idx];
  TCNT1 = 0;
  OCR1A = (uint16_t)(top - 1);
  TIMSK1 = _BV(OCIE1A);
  interrupts();
}

static void adc_setup() {}
#endif

// ---- sampling ------------------------------------------------------------------------
static uint16_t read_channel(uint8_t pin) {
  uint32_t sum = 0;
  for (uint8_t i = 0; i < OVERSAMPLE; i++) sum += analogRead(pin);
  return (uint16_t)(sum / OVERSAMPLE);
}

static void send_due_frame() {
  noInterrupts();
  uint32_t ticks = g_ticks;
  uint32_t tick_us = g_tick_us;
  interrupts();
  uint32_t due = ticks - g_sent_ticks;
  if (due == 0) return;
  // Ticks that loop() was too slow to serve are lost, but their sequence numbers are
  // spent, so the host counts them as dropped instead of seeing a silent stretch in time.
  g_seq += (uint16_t)(due - 1);
  g_sent_ticks = ticks;

  uint8_t payload[DATA_LEN];
  put_u16(payload, g_seq);
  put_u32(payload + 2, tick_us);
  for (uint8_t ch = 0; ch < NUM_CHANNELS; ch++) put_u16(payload + 6 + 2 * ch, read_channel(CHANNEL_PINS[ch]));
  g_seq++;
  // Never block in write(): a host that stopped reading must not stall the sampling.
  if (HOST.availableForWrite() >= FRAME_SIZE) send_packet(MSG_DATA, payload, DATA_LEN);
}

// ---- command parser: a byte-wise state machine ---------------------------------------
enum ParseState : uint8_t { P_SYNC0, P_SYNC1, P_TYPE, P_LEN, P_PAYLOAD, P_CRC0, P_CRC1 };
static ParseState p_state = P_SYNC0;
static uint8_t p_type, p_len, p_pos, p_crc_lo;
static uint8_t p_payload[MAX_PAYLOAD];
static uint16_t p_crc;
static uint32_t p_last_us;

static void handle_command(uint8_t type, const uint8_t *payload, uint8_t len) {
  switch (type) {
    case CMD_IDENTIFY:
      if (len != 0) { send_nak(type, ERR_BAD_LENGTH); return; }
      send_info();
      break;
    case CMD_START:
      if (len != 0) { send_nak(type, ERR_BAD_LENGTH); return; }
      send_ack(type);
      if (!g_streaming) {
        noInterrupts(); g_sent_ticks = g_ticks; interrupts();
        g_streaming = true;
      }
      break;
    case CMD_STOP:
      if (len != 0) { send_nak(type, ERR_BAD_LENGTH); return; }
      g_streaming = false;
      send_ack(type);
      break;
    case CMD_SET_RATE: {
      if (len != 4) { send_nak(type, ERR_BAD_LENGTH); return; }
      uint32_t mhz = get_u32(payload);
      if (mhz < MIN_RATE_MHZ || mhz > MAX_RATE_MHZ) { send_nak(type, ERR_RATE_OUT_OF_RANGE); return; }
      g_rate_mhz = mhz;
      timer_set_rate(mhz);
      noInterrupts(); g_sent_ticks = g_ticks; interrupts();
      send_ack(type);
      break;
    }
    default:
      send_nak(type, ERR_UNKNOWN_COMMAND);
  }
}

static void parse_byte(uint8_t b) {
  uint32_t now = micros();
  if (p_state != P_SYNC0 && now - p_last_us > PARSER_TIMEOUT_US) p_state = P_SYNC0;
  p_last_us = now;
  switch (p_state) {
    case P_SYNC0: if (b == SYNC0) p_state = P_SYNC1; break;
    case P_SYNC1: p_state = (b == SYNC1) ? P_TYPE : (b == SYNC0 ? P_SYNC1 : P_SYNC0); break;
    case P_TYPE: p_type = b; p_crc = crc16_update(0xFFFF, b); p_state = P_LEN; break;
    case P_LEN:
      if (b > MAX_PAYLOAD) { p_state = P_SYNC0; break; }
      p_len = b; p_pos = 0; p_crc = crc16_update(p_crc, b);
      p_state = (b == 0) ? P_CRC0 : P_PAYLOAD;
      break;
    case P_PAYLOAD:
      p_payload[p_pos++] = b; p_crc = crc16_update(p_crc, b);
      if (p_pos == p_len) p_state = P_CRC0;
      break;
    case P_CRC0: p_crc_lo = b; p_state = P_CRC1; break;
    case P_CRC1:
      p_state = P_SYNC0;
      // A command that fails its CRC is dropped silently: its TYPE cannot be trusted,
      // and the host resends what got no reply.
      if (((uint16_t)b << 8 | p_crc_lo) == p_crc) handle_command(p_type, p_payload, p_len);
      break;
  }
}

void setup() {
  HOST.begin(BAUD);
  adc_setup();
  timer_set_rate(g_rate_mhz);
}

void loop() {
  while (HOST.available() > 0) parse_byte((uint8_t)HOST.read());
  if (g_streaming) send_due_frame();
}
