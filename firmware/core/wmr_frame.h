/* Frame layer of the motor-board link (docs/protocol.md §2): CRC-16/CCITT-FALSE, COBS, frame
 * encoding and a streaming frame decoder. Portable C11, no register access, no allocation. */
#ifndef WMR_FRAME_H
#define WMR_FRAME_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

enum {
    WMR_PROTOCOL_VERSION = 1,
    WMR_HEADER_LEN = 4,                    /* version, type, seq (u16 LE) */
    WMR_CRC_LEN = 2,
    WMR_MIN_FRAME_LEN = WMR_HEADER_LEN + WMR_CRC_LEN,
    WMR_MAX_FRAME_LEN = 128,               /* decoded: header + payload + crc */
    WMR_MAX_PAYLOAD_LEN = WMR_MAX_FRAME_LEN - WMR_MIN_FRAME_LEN,
    WMR_MAX_ENCODED_LEN = WMR_MAX_FRAME_LEN + 1,   /* COBS adds one byte to frames < 254 bytes */
    WMR_MAX_WIRE_LEN = WMR_MAX_ENCODED_LEN + 1,    /* + the 0x00 delimiter */
};

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, xorout 0 (check("123456789") = 0x29B1). */
uint16_t wmr_crc16(const uint8_t *data, size_t len, uint16_t crc);
#define WMR_CRC_INIT 0xFFFFu

/* COBS, minimal form (a final full 254-byte block gets no extra code byte). Encode writes at most
 * len + len / 254 + 1 bytes and returns the count, or 0 if cap is too small. Decode takes the bytes
 * between two delimiters and returns the decoded length, or -1 if they are not valid COBS or do not
 * fit in cap. */
size_t wmr_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);
int wmr_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* The wire bytes of one frame, delimiter included; returns their count, 0 if the payload is longer
 * than WMR_MAX_PAYLOAD_LEN or out (>= WMR_MAX_WIRE_LEN bytes is always enough) is too small. */
size_t wmr_frame_encode(uint8_t version, uint8_t type, uint16_t seq, const uint8_t *payload, size_t len,
                        uint8_t *out, size_t cap);

typedef struct {
    uint8_t version;
    uint8_t type;
    uint16_t seq;
    uint8_t payload_len;
    const uint8_t *payload;   /* points into the decoder; valid until the next wmr_decoder_feed */
} wmr_frame;

typedef struct {
    uint32_t bytes;            /* bytes fed */
    uint32_t frames;           /* CRC-valid frames returned */
    uint32_t crc_errors;
    uint32_t framing_errors;   /* bad COBS, oversize, too short */
    uint32_t sequence_gaps;    /* seq != previous + 1 (mod 65536) */
} wmr_decoder_counters;

/* Streaming receiver (the receiver rules of §2): bytes in one at a time, a frame out whenever a
 * delimiter completes a CRC-valid one. Never fails on any input; memory is bounded. */
typedef struct {
    uint8_t pending[WMR_MAX_ENCODED_LEN];
    uint8_t decoded[WMR_MAX_FRAME_LEN];
    size_t pending_len;
    bool discarding;           /* an oversize run: skip up to the next delimiter */
    bool have_seq;
    uint16_t last_seq;
    wmr_decoder_counters counters;
} wmr_decoder;

void wmr_decoder_init(wmr_decoder *decoder);
/* Feed one byte; true when it completed a valid frame, which is then in *frame. */
bool wmr_decoder_feed(wmr_decoder *decoder, uint8_t byte, wmr_frame *frame);

#endif
