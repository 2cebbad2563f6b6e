/* A minimal JSON reader for the host test program only (not firmware): parses a whole
 * document into a fixed pool of nodes; strings point into the source text. */
#ifndef JSON_MIN_H
#define JSON_MIN_H

#include <stddef.h>

enum json_kind { JSON_NULL, JSON_BOOL, JSON_NUMBER, JSON_STRING, JSON_ARRAY, JSON_OBJECT };

typedef struct {
    enum json_kind kind;
    const char *str; /* JSON_STRING: raw text between the quotes (escapes kept) */
    size_t len;
    long number;     /* JSON_NUMBER (integers only), JSON_BOOL */
    const char *key; /* member name when inside an object */
    size_t key_len;
    int first_child; /* -1 when none */
    int next;        /* next sibling, -1 when none */
} json_node;

/* Parse text into pool; returns the root index or -1 (error message in *err). */
int json_parse(const char *text, json_node *pool, int pool_size, const char **err);

/* Member of an object by name, or -1. */
int json_get(const json_node *pool, int object, const char *key);

#endif
