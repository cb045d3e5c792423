/* Frame layer (docs/protocol.md §2); see wmr_frame.h. */
#include "wmr_frame.h"

uint16_t wmr_crc16(const uint8_t *data, size_t len, uint16_t crc)
{
    /* Bitwise, 8 shifts per byte: at most 128-byte frames at a few kHz, about 1 µs per frame at
     * 168 MHz, so the 512-byte table of protocol.md §2 buys nothing the timing budget needs. */
    while (len--) {
        crc ^= (uint16_t)(*data++ << 8);
        for (int bit = 0; bit < 8; bit++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

size_t wmr_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    if (cap < len + len / 254 + 1)
        return 0;
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < len; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
            continue;
        }
        out[o++] = in[i];
        if (++code == 0xFF) {
            out[code_at] = code;
            code = 1;
            if (i + 1 == len)
                return o;   /* ends with a full block: no final code byte (minimal form) */
            code_at = o++;
        }
    }
    out[code_at] = code;
    return o;
}

int wmr_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    size_t i = 0, o = 0;
    while (i < len) {
        uint8_t code = in[i];
        if (code == 0 || i + code > len || o + code - 1u > cap)
            return -1;
        for (uint8_t k = 1; k < code; k++)
            out[o++] = in[i + k];
        i += code;
        if (code != 0xFF && i < len) {
            if (o >= cap)
                return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}

size_t wmr_frame_encode(uint8_t version, uint8_t type, uint16_t seq, const uint8_t *payload, size_t len,
                        uint8_t *out, size_t cap)
{
    uint8_t raw[WMR_MAX_FRAME_LEN];
    if (len > WMR_MAX_PAYLOAD_LEN)
        return 0;
    raw[0] = version;
    raw[1] = type;
    raw[2] = (uint8_t)seq;
    raw[3] = (uint8_t)(seq >> 8);
    for (size_t i = 0; i < len; i++)
        raw[WMR_HEADER_LEN + i] = payload[i];
    size_t body = WMR_HEADER_LEN + len;
    uint16_t crc = wmr_crc16(raw, body, WMR_CRC_INIT);
    raw[body] = (uint8_t)crc;
    raw[body + 1] = (uint8_t)(crc >> 8);
    if (cap == 0)
        return 0;
    size_t n = wmr_cobs_encode(raw, body + WMR_CRC_LEN, out, cap - 1);
    if (n == 0)
        return 0;
    out[n] = 0;
    return n + 1;
}

void wmr_decoder_init(wmr_decoder *decoder)
{
    *decoder = (wmr_decoder){0};
}

static bool decode_piece(wmr_decoder *d, wmr_frame *frame)
{
    wmr_decoder_counters *c = &d->counters;
    if (d->pending_len <= WMR_MIN_FRAME_LEN) {   /* 6 decoded bytes need 7 encoded */
        c->framing_errors++;
        return false;
    }
    int n = wmr_cobs_decode(d->pending, d->pending_len, d->decoded, sizeof d->decoded);
    if (n < WMR_MIN_FRAME_LEN) {
        c->framing_errors++;
        return false;
    }
    size_t body = (size_t)n - WMR_CRC_LEN;
    uint16_t sent = (uint16_t)(d->decoded[body] | d->decoded[body + 1] << 8);
    if (wmr_crc16(d->decoded, body, WMR_CRC_INIT) != sent) {
        c->crc_errors++;
        return false;
    }
    uint16_t seq = (uint16_t)(d->decoded[2] | d->decoded[3] << 8);
    if (d->have_seq && seq != (uint16_t)(d->last_seq + 1u))
        c->sequence_gaps++;
    d->have_seq = true;
    d->last_seq = seq;
    c->frames++;
    *frame = (wmr_frame){.version = d->decoded[0], .type = d->decoded[1], .seq = seq,
                         .payload_len = (uint8_t)(body - WMR_HEADER_LEN), .payload = d->decoded + WMR_HEADER_LEN};
    return true;
}

bool wmr_decoder_feed(wmr_decoder *d, uint8_t byte, wmr_frame *frame)
{
    d->counters.bytes++;
    if (byte == 0) {
        bool done = false;
        if (!d->discarding && d->pending_len > 0)
            done = decode_piece(d, frame);
        d->pending_len = 0;
        d->discarding = false;
        return done;
    }
    if (d->discarding)
        return false;
    if (d->pending_len == sizeof d->pending) {
        d->counters.framing_errors++;   /* counted once, discarded up to the next delimiter */
        d->pending_len = 0;
        d->discarding = true;
        return false;
    }
    d->pending[d->pending_len++] = byte;
    return false;
}
