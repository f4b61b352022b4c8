/*
 * Example receiver: reads a candump -L log on stdin ("(1700000000.123456) can0 0C0#0011..."),
 * prints one line per decoded set and per rejected frame:
 *
 *   ATT n=12 ctr=3 tov_us=... roll=... pitch=... heading=... rate=x,y,z mode=3 status=0x0007 rp=1 hdg=1 valid=1 usable=1
 *   ACC n=40 roll_sigma=... pitch_sigma=... heading_sigma=...
 *   DIAG n=200 ctr=5
 *   REJ n=17 id=0x0C0 reason=CRC
 *
 * n is the frame's number in the log (1 = first frame); angles in degrees, rates in deg/s.
 * Live: candump -L can0 | ./shipatt_receiver
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "shipatt_rx.h"

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* "(sec.usec) iface ID#HEX"; returns the payload length, or -1 for a line that is not a data frame */
static int parse_line(const char *line, int64_t *t_us, uint32_t *can_id, uint8_t *data)
{
    long long sec;
    long usec;
    char iface[32], frame[64];

    if (sscanf(line, " (%lld.%6ld) %31s %63s", &sec, &usec, iface, frame) != 4) {
        return -1;
    }
    char *hash = strchr(frame, '#');
    if (hash == NULL || hash[1] == '#' || hash[1] == 'R') {
        return -1;          /* CAN FD or remote frame: not protocol v1 */
    }
    *hash = '\0';
    char *end;
    unsigned long id = strtoul(frame, &end, 16);
    if (*end != '\0' || (id & 0x20000000ul) != 0ul) {
        return -1;          /* error frame */
    }
    int n = 0;
    for (const char *p = hash + 1; p[0] != '\0' && p[0] != '\n'; p += 2) {
        int hi = hexval(p[0]), lo = hexval(p[1]);
        if (hi < 0 || lo < 0 || n >= 64) {
            return -1;
        }
        if (n < 8) {
            data[n] = (uint8_t)(hi * 16 + lo);
        }
        n++;
    }
    *t_us = (int64_t)sec * 1000000 + usec;
    *can_id = (uint32_t)id;
    return n;
}

int main(void)
{
    static struct shipatt_rx rx;
    char line[256];
    long n = 0, skipped = 0;

    shipatt_rx_init(&rx);
    while (fgets(line, sizeof line, stdin) != NULL) {
        int64_t t_us;
        uint32_t can_id;
        uint8_t data[8];
        int len = parse_line(line, &t_us, &can_id, data);
        if (len < 0) {
            skipped++;
            continue;
        }
        n++;
        if (len > 8) {
            len = 9;        /* longer than classic CAN: a DLC rejection all the same */
        }
        enum shipatt_result r = shipatt_rx_frame(&rx, can_id, data, (size_t)len);
        if (r < 0) {
            printf("REJ n=%ld id=0x%03" PRIX32 " reason=%s\n", n, can_id, shipatt_result_name(r));
        } else if (r == SHIPATT_SET_COMPLETE && rx.done_set == (int)SHIPATT_SET_STERN_OUTPUT) {
            struct shipatt_attitude a;
            shipatt_decode_attitude(&rx, t_us, &a);
            printf("ATT n=%ld ctr=%u tov_us=%" PRId64 " roll=%.6f pitch=%.6f heading=%.6f "
                   "rate=%.6f,%.6f,%.6f mode=%u status=0x%04X rp=%u hdg=%u valid=%d usable=%d\n",
                   n, a.counter, a.tov_us, a.roll_deg, a.pitch_deg, a.heading_deg,
                   a.rate_dps[0], a.rate_dps[1], a.rate_dps[2], a.mode, a.status,
                   a.rp_integrity, a.heading_integrity,
                   a.att_valid ? 1 : 0, shipatt_attitude_usable(&a) ? 1 : 0);
        } else if (r == SHIPATT_SET_COMPLETE && rx.done_set == (int)SHIPATT_SET_STERN_ACCURACY) {
            struct shipatt_accuracy acc;
            shipatt_decode_accuracy(&rx, &acc);
            printf("ACC n=%ld roll_sigma=%.6f pitch_sigma=%.6f heading_sigma=%.6f\n",
                   n, acc.roll_sigma_deg, acc.pitch_sigma_deg, acc.heading_sigma_deg);
        } else if (r == SHIPATT_SET_COMPLETE) {
            printf("%s n=%ld ctr=%d\n", shipatt_set_name[rx.done_set], n, data[1] & 0x0F);
        }
    }
    fprintf(stderr, "shipatt_receiver: %ld frames, %ld other lines skipped, %" PRIu32 " frames lost (counter skips)\n",
            n, skipped, rx.lost_frames);
    return 0;
}
