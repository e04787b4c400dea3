/* A few assertion macros for the host-side C tests; failures print file:line and count. */
#ifndef EXO_CHECK_H
#define EXO_CHECK_H

#include <stdio.h>

static int check_failures;
static int check_count;

#define CHECK(condition)                                                              \
    do {                                                                              \
        check_count++;                                                                \
        if (!(condition)) {                                                           \
            check_failures++;                                                         \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #condition); \
        }                                                                             \
    } while (0)

#define CHECK_EQ(actual, expected)                                                    \
    do {                                                                              \
        long long check_a = (long long)(actual), check_e = (long long)(expected);     \
        check_count++;                                                                \
        if (check_a != check_e) {                                                     \
            check_failures++;                                                         \
            fprintf(stderr, "%s:%d: %s is %lld, expected %lld\n", __FILE__, __LINE__, \
                    #actual, check_a, check_e);                                       \
        }                                                                             \
    } while (0)

static int check_report(const char *name)
{
    printf("%s: %d checks, %d failed\n", name, check_count, check_failures);
    return check_failures ? 1 : 0;
}

#endif
