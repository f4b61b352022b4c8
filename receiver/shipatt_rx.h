/*
 * shipatt receiver: what the cantools-generated code does not do (docs/protocol.md).
 *
 * - E2E check per frame: CRC-8 H2F (poly 0x2F, init 0xFF, xor 0xFF) over bytes 1..7 and the
 *   data ID (E2E_DataID + 16 * counter) mod 256; the alive counter (repeat rejected, skip counted
 *   as lost frames);
 * - the DBC [min|max] of every signal (generated range checks);
 * - set assembly: STERN_ATTITUDE, STERN_TIME and STERN_RATE with one counter value form one
 *   output set, so the attitude is bound to its time of validity STERN_TOV;
 * - the validity rules (shipatt_attitude_usable, the one place to change them).
 *
 * Receive order, as the Python receiver (firmware_py/codec.py): DLC -> CRC -> counter -> range
 * -> set assembly. Not thread-safe: one struct shipatt_rx per bus.
 */
#ifndef SHIPATT_RX_H
#define SHIPATT_RX_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "generated/shipatt_v1_protocol.h"

#define SHIPATT_FRAME_LEN 8u
#define SHIPATT_MAX_SET 8u

enum shipatt_result {
    SHIPATT_IGNORED = 2,            /* not a message the receiver reads (other bus traffic) */
    SHIPATT_SET_COMPLETE = 1,       /* the frame completed its set (shipatt_rx.done_set) */
    SHIPATT_ACCEPTED = 0,           /* accepted; its set is not complete yet */
    SHIPATT_REJECT_DLC = -1,        /* payload length is not 8 */
    SHIPATT_REJECT_CRC = -2,        /* E2E CRC mismatch: corrupted, or sent under another id */
    SHIPATT_REJECT_COUNTER = -3,    /* alive counter repeated */
    SHIPATT_REJECT_RANGE = -4,      /* a signal outside its DBC [min|max] */
    SHIPATT_REJECT_INCOMPLETE = -5  /* accepted, but it abandoned an incomplete set */
};

struct shipatt_rx {
    int last_counter[SHIPATT_N_MESSAGES];       /* -1: none yet */
    int set_counter[SHIPATT_N_SETS];            /* counter of the set being assembled, -1: none */
    uint8_t set_have[SHIPATT_N_SETS];           /* bit i: frame i of the set received */
    uint8_t frames[SHIPATT_N_SETS][SHIPATT_MAX_SET][SHIPATT_FRAME_LEN];
    uint32_t lost_frames;                       /* from counter skips */
    int done_set;                               /* set completed by the last SHIPATT_SET_COMPLETE */
};

/* One STERN_OUTPUT set, decoded. */
struct shipatt_attitude {
    int64_t tov_us;             /* STERN_TOV unwrapped to the nearest of the reference time */
    double roll_deg, pitch_deg, heading_deg;
    double rate_dps[3];         /* body x (starboard), y (forward), z (up) */
    uint8_t mode;               /* SHIPATT_V1_STERN_TIME_MODE_*_CHOICE */
    uint16_t status;            /* SHIPATT_STATUS_* */
    bool att_valid;             /* STERN_ATTITUDE.ATT_VALID */
    uint8_t rp_integrity;       /* v1.1 STERN_TIME.RP_INTEGRITY: 0 not reported (v1.0 unit), 1 GOOD, 2 DEGRADED, 3 INVALID */
    uint8_t heading_integrity;  /* v1.1 STERN_TIME.HEADING_INTEGRITY, as rp_integrity */
    uint8_t counter;
};

struct shipatt_accuracy {
    double roll_sigma_deg, pitch_sigma_deg, heading_sigma_deg;
};

uint8_t shipatt_crc8_h2f(const uint8_t *data, size_t len, uint8_t crc);
/* CRC of an 8-byte frame (byte 0 not included) for a message's E2E_DataID. */
uint8_t shipatt_frame_crc(const uint8_t *frame, uint8_t data_id);
/* The value congruent to wire mod 2^bits nearest to ref. */
int64_t shipatt_unwrap(uint64_t wire, unsigned bits, int64_t ref);

void shipatt_rx_init(struct shipatt_rx *rx);
/* Forget counters and partial sets (after a bus-off or a gap). */
void shipatt_rx_reset(struct shipatt_rx *rx);
enum shipatt_result shipatt_rx_frame(struct shipatt_rx *rx, uint32_t can_id, const uint8_t *data, size_t len);
const char *shipatt_result_name(enum shipatt_result r);

/* After SHIPATT_SET_COMPLETE with done_set == SHIPATT_SET_STERN_OUTPUT / _STERN_ACCURACY. */
void shipatt_decode_attitude(const struct shipatt_rx *rx, int64_t ref_us, struct shipatt_attitude *out);
void shipatt_decode_accuracy(const struct shipatt_rx *rx, struct shipatt_accuracy *out);

/* Validity rules: may the receiver steer the antenna with this attitude? */
bool shipatt_attitude_usable(const struct shipatt_attitude *a);

#endif
