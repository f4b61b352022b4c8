/* shipatt receiver: E2E, alive counter, set assembly, validity rules (see shipatt_rx.h). */
#include "shipatt_rx.h"

#include "generated/shipatt_v1.h"

#define COUNTER_MASK 0x0Fu
#define COUNTER_MODULO 16u
#define CRC_INIT 0xFFu
#define CRC_XOR_OUT 0xFFu
#define POLY_H2F 0x2Fu

uint8_t shipatt_crc8_h2f(const uint8_t *data, size_t len, uint8_t crc)
{
    /* bitwise: a receiver checks ~300 frames/s, a table buys nothing worth 256 bytes of flash */
    for (size_t i = 0; i < len; i++) {
        crc ^= data[i];
        for (int b = 0; b < 8; b++) {
            crc = (crc & 0x80u) ? (uint8_t)((crc << 1) ^ POLY_H2F) : (uint8_t)(crc << 1);
        }
    }
    return crc;
}

uint8_t shipatt_frame_crc(const uint8_t *frame, uint8_t data_id)
{
    uint8_t id = (uint8_t)(data_id + COUNTER_MODULO * (frame[1] & COUNTER_MASK));
    uint8_t crc = shipatt_crc8_h2f(&frame[1], SHIPATT_FRAME_LEN - 1u, CRC_INIT);

    return (uint8_t)(shipatt_crc8_h2f(&id, 1u, crc) ^ CRC_XOR_OUT);
}

int64_t shipatt_unwrap(uint64_t wire, unsigned bits, int64_t ref)
{
    uint64_t half = 1ull << (bits - 1u);
    uint64_t mask = (bits >= 64u) ? ~0ull : ((1ull << bits) - 1u);
    uint64_t d = (wire - (uint64_t)ref + half) & mask;

    return ref + (int64_t)d - (int64_t)half;
}

void shipatt_rx_reset(struct shipatt_rx *rx)
{
    for (unsigned i = 0; i < SHIPATT_N_MESSAGES; i++) {
        rx->last_counter[i] = -1;
    }
    for (unsigned s = 0; s < SHIPATT_N_SETS; s++) {
        rx->set_counter[s] = -1;
        rx->set_have[s] = 0u;
    }
    rx->done_set = -1;
}

void shipatt_rx_init(struct shipatt_rx *rx)
{
    shipatt_rx_reset(rx);
    rx->lost_frames = 0u;
}

static int find_message(uint32_t can_id)
{
    for (unsigned i = 0; i < SHIPATT_N_MESSAGES; i++) {
        if (shipatt_messages[i].can_id == can_id) {
            return (int)i;
        }
    }
    return -1;
}

enum shipatt_result shipatt_rx_frame(struct shipatt_rx *rx, uint32_t can_id, const uint8_t *data, size_t len)
{
    int i = find_message(can_id);

    if (i < 0) {
        return SHIPATT_IGNORED;
    }
    const struct shipatt_message_info *m = &shipatt_messages[i];
    if (len != SHIPATT_FRAME_LEN) {
        return SHIPATT_REJECT_DLC;
    }
    if (data[0] != shipatt_frame_crc(data, m->data_id)) {
        return SHIPATT_REJECT_CRC;
    }
    /* the counter is judged only on frames that pass the CRC */
    int c = data[1] & COUNTER_MASK;
    if (rx->last_counter[i] >= 0) {
        unsigned d = (unsigned)(c - rx->last_counter[i]) & COUNTER_MASK;
        if (d == 0u) {
            return SHIPATT_REJECT_COUNTER;
        }
        rx->lost_frames += d - 1u;
    }
    rx->last_counter[i] = c;
    if (!m->in_range(data)) {
        return SHIPATT_REJECT_RANGE;
    }
    /* set assembly: frames with equal counters, in any order; a newer counter abandons the set */
    unsigned s = m->set;
    bool abandoned = false;
    if (rx->set_counter[s] != c) {
        abandoned = rx->set_have[s] != 0u;
        rx->set_counter[s] = c;
        rx->set_have[s] = 0u;
    }
    for (unsigned k = 0; k < SHIPATT_FRAME_LEN; k++) {
        rx->frames[s][m->index][k] = data[k];
    }
    rx->set_have[s] |= (uint8_t)(1u << m->index);
    if (rx->set_have[s] == (uint8_t)((1u << shipatt_set_size[s]) - 1u)) {
        rx->set_have[s] = 0u;
        rx->set_counter[s] = -1;
        rx->done_set = (int)s;
        return SHIPATT_SET_COMPLETE;
    }
    return abandoned ? SHIPATT_REJECT_INCOMPLETE : SHIPATT_ACCEPTED;
}

const char *shipatt_result_name(enum shipatt_result r)
{
    switch (r) {
    case SHIPATT_IGNORED: return "IGNORED";
    case SHIPATT_SET_COMPLETE: return "SET_COMPLETE";
    case SHIPATT_ACCEPTED: return "ACCEPTED";
    case SHIPATT_REJECT_DLC: return "DLC";
    case SHIPATT_REJECT_CRC: return "CRC";
    case SHIPATT_REJECT_COUNTER: return "COUNTER";
    case SHIPATT_REJECT_RANGE: return "RANGE";
    case SHIPATT_REJECT_INCOMPLETE: return "INCOMPLETE";
    }
    return "?";
}

void shipatt_decode_attitude(const struct shipatt_rx *rx, int64_t ref_us, struct shipatt_attitude *out)
{
    const uint8_t (*f)[SHIPATT_FRAME_LEN] = rx->frames[SHIPATT_SET_STERN_OUTPUT];
    struct shipatt_v1_stern_attitude_t att;
    struct shipatt_v1_stern_time_t tim;
    struct shipatt_v1_stern_rate_t rate;

    /* indices: the set's order in generated/shipatt_v1_protocol.c (ATTITUDE, TIME, RATE) */
    (void)shipatt_v1_stern_attitude_unpack(&att, f[0], SHIPATT_FRAME_LEN);
    (void)shipatt_v1_stern_time_unpack(&tim, f[1], SHIPATT_FRAME_LEN);
    (void)shipatt_v1_stern_rate_unpack(&rate, f[2], SHIPATT_FRAME_LEN);
    out->roll_deg = shipatt_v1_stern_attitude_roll_decode(att.roll);
    out->pitch_deg = shipatt_v1_stern_attitude_pitch_decode(att.pitch);
    out->heading_deg = shipatt_v1_stern_attitude_heading_decode(att.heading);
    out->att_valid = att.att_valid != 0u;
    out->tov_us = shipatt_unwrap(tim.stern_tov, 32u, ref_us);
    out->mode = tim.mode;
    out->status = shipatt_stern_status(&tim);
    out->rp_integrity = tim.rp_integrity;
    out->heading_integrity = tim.heading_integrity;
    out->rate_dps[0] = shipatt_v1_stern_rate_rate_x_decode(rate.rate_x);
    out->rate_dps[1] = shipatt_v1_stern_rate_rate_y_decode(rate.rate_y);
    out->rate_dps[2] = shipatt_v1_stern_rate_rate_z_decode(rate.rate_z);
    out->counter = att.e2_e_counter;
}

void shipatt_decode_accuracy(const struct shipatt_rx *rx, struct shipatt_accuracy *out)
{
    struct shipatt_v1_stern_accuracy_t a;

    (void)shipatt_v1_stern_accuracy_unpack(&a, rx->frames[SHIPATT_SET_STERN_ACCURACY][0], SHIPATT_FRAME_LEN);
    out->roll_sigma_deg = shipatt_v1_stern_accuracy_roll_sigma_decode(a.roll_sigma);
    out->pitch_sigma_deg = shipatt_v1_stern_accuracy_pitch_sigma_decode(a.pitch_sigma);
    out->heading_sigma_deg = shipatt_v1_stern_accuracy_heading_sigma_decode(a.heading_sigma);
}

bool shipatt_attitude_usable(const struct shipatt_attitude *a)
{
    /* The unit sets ATT_VALID only when its own checks pass; a receiver also refuses a set
     * that says FAULT or a mode without a solution, and (protocol v1.1) a channel the unit
     * reports INVALID. 0 = not reported (a v1.0 unit): ATT_VALID decides alone. DEGRADED is
     * usable with the reported sigma (STERN_ACCURACY); a receiver that needs GOOD tests it. */
    if (!a->att_valid || (a->status & SHIPATT_STATUS_FAULT) != 0u) {
        return false;
    }
    if (a->rp_integrity == SHIPATT_V1_STERN_TIME_RP_INTEGRITY_INVALID_CHOICE
        || a->heading_integrity == SHIPATT_V1_STERN_TIME_HEADING_INTEGRITY_INVALID_CHOICE) {
        return false;
    }
    switch (a->mode) {
    case SHIPATT_V1_STERN_TIME_MODE_COARSE_CHOICE:
    case SHIPATT_V1_STERN_TIME_MODE_FINE_CHOICE:
    case SHIPATT_V1_STERN_TIME_MODE_ALIGNED_CHOICE:
    case SHIPATT_V1_STERN_TIME_MODE_COASTING_CHOICE:
        return true;
    default:
        return false;
    }
}
