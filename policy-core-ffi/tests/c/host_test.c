/*
 * Host test of the C interface, as C firmware uses it: static buffers only, the header's
 * constants, every call's refusals. Built and run by tests/c_host.rs.
 *
 *   host_test BLOB < commands
 *
 * First it checks the interface itself from C (misuse codes, status names, constants)
 * and prints "checks ok". Then it reads commands from stdin, one per line:
 *   "R"                 subsume_policy_reset; prints "R <status>"
 *   "S <28 hex words>"  subsume_policy_step on the floats with those IEEE-754 bit
 *                       patterns; prints "S <status> <behaviour> <5 hex words>"
 * The Rust side computes the same lines with policy-core's Policy::step.
 * Exit status: 0, or 1 with a message on stderr at the first failed check.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "subsume_policy.h"

_Static_assert(SUBSUME_INPUT_LEN == 28, "policy input is 28 floats");
_Static_assert(SUBSUME_OUTPUT_LEN == 5, "action is 5 floats");
_Static_assert(sizeof(subsume_status_t) == 4, "subsume_status_t is an int32_t");
_Static_assert(SUBSUME_INPUT_DESIRED_GOAL + 3 == SUBSUME_INPUT_LEN, "goal is last");
_Static_assert(SUBSUME_OUTPUT_GRIPPER + 1 == SUBSUME_OUTPUT_LEN, "gripper is last");

/* The largest golden blob is 180,893 bytes (deployed-f32). */
static uint8_t blob[256 * 1024];
static uint8_t damaged[256 * 1024];
/* What firmware would do: a static object sized by the compile-time bounds. */
static _Alignas(SUBSUME_POLICY_MAX_ALIGN) uint8_t mem[SUBSUME_POLICY_MAX_SIZE];
static _Alignas(SUBSUME_POLICY_MAX_ALIGN) uint8_t spare[SUBSUME_POLICY_MAX_SIZE + 8];

static int failures;

#define CHECK(cond)                                                            \
    do {                                                                       \
        if (!(cond)) {                                                         \
            fprintf(stderr, "host_test.c:%d: check failed: %s\n", __LINE__,    \
                    #cond);                                                    \
            failures++;                                                        \
        }                                                                      \
    } while (0)

#define EXPECT(call, want)                                                     \
    do {                                                                       \
        subsume_status_t got_ = (call);                                        \
        if (got_ != (want)) {                                                  \
            fprintf(stderr, "host_test.c:%d: %s returned %s, expected %s\n",   \
                    __LINE__, #call, subsume_status_name(got_),                \
                    subsume_status_name(want));                                \
            failures++;                                                        \
        }                                                                      \
    } while (0)

/* Every code with its name as the preprocessor spells the enumerator. */
#define NAMED(code) {code, #code}
static const struct {
    subsume_status_t code;
    const char *name;
} codes[] = {
    NAMED(SUBSUME_STATUS_OK),
    NAMED(SUBSUME_STATUS_NULL_POINTER),
    NAMED(SUBSUME_STATUS_BUFFER_TOO_SMALL),
    NAMED(SUBSUME_STATUS_MISALIGNED),
    NAMED(SUBSUME_STATUS_OVERLAP),
    NAMED(SUBSUME_STATUS_BLOB_TOO_LARGE),
    NAMED(SUBSUME_STATUS_INVALID_HANDLE),
    NAMED(SUBSUME_STATUS_TRUNCATED),
    NAMED(SUBSUME_STATUS_BAD_MAGIC),
    NAMED(SUBSUME_STATUS_UNSUPPORTED_VERSION),
    NAMED(SUBSUME_STATUS_CRC_MISMATCH),
    NAMED(SUBSUME_STATUS_MALFORMED_HEADER),
    NAMED(SUBSUME_STATUS_BAD_CLIP),
    NAMED(SUBSUME_STATUS_MISSING_TENSOR),
    NAMED(SUBSUME_STATUS_UNEXPECTED_TENSOR),
    NAMED(SUBSUME_STATUS_TENSOR_OUT_OF_ORDER),
    NAMED(SUBSUME_STATUS_SHAPE_MISMATCH),
    NAMED(SUBSUME_STATUS_DTYPE_MISMATCH),
    NAMED(SUBSUME_STATUS_BAD_OFFSET),
    NAMED(SUBSUME_STATUS_BAD_LENGTH),
    NAMED(SUBSUME_STATUS_TRAILING_DATA),
    NAMED(SUBSUME_STATUS_NON_FINITE_WEIGHT),
    NAMED(SUBSUME_STATUS_BAD_SCALE),
    NAMED(SUBSUME_STATUS_BAD_NORMALIZER),
    NAMED(SUBSUME_STATUS_PRECISION_NOT_BUILT),
    NAMED(SUBSUME_STATUS_NON_FINITE_INPUT),
    NAMED(SUBSUME_STATUS_NON_FINITE_NOISE),
    NAMED(SUBSUME_STATUS_NON_FINITE_OUTPUT),
    NAMED(SUBSUME_STATUS_HEAD_MISSING),
};

static uint32_t bits_of(float f) {
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
}

static float float_of(uint32_t u) {
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

/* Everything the interface refuses, from C. `len` bytes of a valid blob are in `blob`. */
static void check_interface(size_t len) {
    subsume_policy_t *p = (subsume_policy_t *)(void *)spare; /* not NULL: must be reset */
    size_t size = subsume_policy_size();
    float in[SUBSUME_INPUT_LEN] = {0};
    float out[SUBSUME_OUTPUT_LEN];
    uint8_t behaviour = 0xEE;
    size_t i;

    CHECK(size > 0 && size <= SUBSUME_POLICY_MAX_SIZE);
    CHECK(subsume_policy_align() <= SUBSUME_POLICY_MAX_ALIGN);

    EXPECT(subsume_policy_init(mem, sizeof mem, blob, len, NULL), SUBSUME_STATUS_NULL_POINTER);
    EXPECT(subsume_policy_init(NULL, sizeof mem, blob, len, &p), SUBSUME_STATUS_NULL_POINTER);
    CHECK(p == NULL);
    EXPECT(subsume_policy_init(mem, sizeof mem, NULL, len, &p), SUBSUME_STATUS_NULL_POINTER);
    EXPECT(subsume_policy_init(mem, size - 1, blob, len, &p), SUBSUME_STATUS_BUFFER_TOO_SMALL);
    EXPECT(subsume_policy_init(spare + 1, size, blob, len, &p), SUBSUME_STATUS_MISALIGNED);
    EXPECT(subsume_policy_init(mem, sizeof mem, blob, 3, &p), SUBSUME_STATUS_TRUNCATED);
    memcpy(damaged, blob, len);
    damaged[len / 2] ^= 0x10; /* one bit of the data: the CRC catches it */
    EXPECT(subsume_policy_init(mem, sizeof mem, damaged, len, &p), SUBSUME_STATUS_CRC_MISMATCH);
    EXPECT(subsume_policy_init(mem, sizeof mem, blob, len - 1, &p), SUBSUME_STATUS_CRC_MISMATCH);
    CHECK(p == NULL);

    /* Never initialised: refused by its missing mark. */
    memset(spare, 0, sizeof spare);
    EXPECT(subsume_policy_reset((subsume_policy_t *)(void *)spare), SUBSUME_STATUS_INVALID_HANDLE);
    EXPECT(subsume_policy_step(NULL, in, out, NULL), SUBSUME_STATUS_NULL_POINTER);
    EXPECT(subsume_policy_reset(NULL), SUBSUME_STATUS_NULL_POINTER);

    /* A real object: NaN and infinity are refused with the safe action. */
    EXPECT(subsume_policy_init(mem, sizeof mem, blob, len, &p), SUBSUME_STATUS_OK);
    CHECK((void *)p == (void *)mem);
    EXPECT(subsume_policy_step(p, NULL, out, NULL), SUBSUME_STATUS_NULL_POINTER);
    EXPECT(subsume_policy_step(p, in, NULL, NULL), SUBSUME_STATUS_NULL_POINTER);
    in[SUBSUME_INPUT_OBJECT_POS + 2] = NAN;
    for (i = 0; i < SUBSUME_OUTPUT_LEN; i++) out[i] = 9.0f;
    EXPECT(subsume_policy_step(p, in, out, &behaviour), SUBSUME_STATUS_NON_FINITE_INPUT);
    for (i = 0; i < SUBSUME_OUTPUT_LEN; i++) CHECK(out[i] == 0.0f);
    CHECK(behaviour == 0xEE);
    in[SUBSUME_INPUT_OBJECT_POS + 2] = INFINITY;
    EXPECT(subsume_policy_step(p, in, out, NULL), SUBSUME_STATUS_NON_FINITE_INPUT);
    in[SUBSUME_INPUT_OBJECT_POS + 2] = 0.0f;
    EXPECT(subsume_policy_step(p, in, out, &behaviour), SUBSUME_STATUS_OK);
    for (i = 0; i < SUBSUME_OUTPUT_LEN; i++) CHECK(out[i] >= -1.0f && out[i] <= 1.0f);
    CHECK(behaviour <= SUBSUME_BEHAVIOUR_RETRACT || behaviour == SUBSUME_BEHAVIOUR_NONE);
    /* Leave the object as init made it, for the command stream. */
    EXPECT(subsume_policy_reset(p), SUBSUME_STATUS_OK);

    /* Names: each code's is its enumerator's spelling, and all are distinct. */
    for (i = 0; i < sizeof codes / sizeof codes[0]; i++) {
        const char *name = subsume_status_name(codes[i].code);
        CHECK(name != NULL && strcmp(name, codes[i].name) == 0);
        if (i > 0) CHECK(codes[i].code > codes[i - 1].code);
    }
    CHECK(strcmp(subsume_status_name(-1), "SUBSUME_STATUS_UNKNOWN") == 0);
    CHECK(strcmp(subsume_status_name(1000), "SUBSUME_STATUS_UNKNOWN") == 0);
}

int main(int argc, char **argv) {
    FILE *f;
    size_t len;
    subsume_policy_t *p = NULL;
    char line[1024];

    if (argc != 2) {
        fprintf(stderr, "usage: %s BLOB < commands\n", argv[0]);
        return 2;
    }
    f = fopen(argv[1], "rb");
    if (f == NULL) {
        perror(argv[1]);
        return 2;
    }
    len = fread(blob, 1, sizeof blob, f);
    fclose(f);
    if (len == 0 || len == sizeof blob) {
        fprintf(stderr, "%s: empty or larger than %zu bytes\n", argv[1], sizeof blob);
        return 2;
    }

    check_interface(len);
    if (failures) return 1;
    printf("checks ok\n");

    EXPECT(subsume_policy_init(mem, sizeof mem, blob, len, &p), SUBSUME_STATUS_OK);
    if (failures) return 1;
    while (fgets(line, sizeof line, stdin) != NULL) {
        if (line[0] == 'R') {
            printf("R %d\n", (int)subsume_policy_reset(p));
        } else if (line[0] == 'S') {
            float in[SUBSUME_INPUT_LEN], out[SUBSUME_OUTPUT_LEN];
            uint8_t behaviour = 0xEE;
            const char *at = line + 1;
            subsume_status_t s;
            int i;
            for (i = 0; i < SUBSUME_INPUT_LEN; i++) {
                char *end;
                unsigned long u = strtoul(at, &end, 16);
                if (end == at) {
                    fprintf(stderr, "bad step line: %s", line);
                    return 1;
                }
                in[i] = float_of((uint32_t)u);
                at = end;
            }
            s = subsume_policy_step(p, in, out, &behaviour);
            printf("S %d %u", (int)s, (unsigned)behaviour);
            for (i = 0; i < SUBSUME_OUTPUT_LEN; i++) printf(" %08x", (unsigned)bits_of(out[i]));
            printf("\n");
        } else {
            fprintf(stderr, "unknown command: %s", line);
            return 1;
        }
    }
    return failures ? 1 : 0;
}
