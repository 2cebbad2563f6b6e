#include "json_min.h"

#include <stdlib.h>
#include <string.h>

typedef struct {
    const char *p;
    json_node *pool;
    int size;
    int used;
    const char *err;
} parser;

static void skip_ws(parser *ps)
{
    while (*ps->p == ' ' || *ps->p == '\n' || *ps->p == '\r' || *ps->p == '\t') {
        ps->p++;
    }
}

static int new_node(parser *ps, enum json_kind kind)
{
    json_node *n;
    if (ps->used >= ps->size) {
        ps->err = "node pool exhausted";
        return -1;
    }
    n = &ps->pool[ps->used];
    memset(n, 0, sizeof(*n));
    n->kind = kind;
    n->first_child = -1;
    n->next = -1;
    return ps->used++;
}

static int parse_string_raw(parser *ps, const char **s, size_t *len)
{
    const char *start;
    if (*ps->p != '"') {
        ps->err = "expected a string";
        return -1;
    }
    start = ++ps->p;
    while (*ps->p && *ps->p != '"') {
        ps->p += (*ps->p == '\\' && ps->p[1]) ? 2 : 1;
    }
    if (*ps->p != '"') {
        ps->err = "unterminated string";
        return -1;
    }
    *s = start;
    *len = (size_t)(ps->p - start);
    ps->p++;
    return 0;
}

static int parse_value(parser *ps, int depth);

static int parse_container(parser *ps, int depth, int is_object)
{
    int node = new_node(ps, is_object ? JSON_OBJECT : JSON_ARRAY);
    int last = -1;
    char close = is_object ? '}' : ']';
    if (node < 0) {
        return -1;
    }
    ps->p++;
    skip_ws(ps);
    if (*ps->p == close) {
        ps->p++;
        return node;
    }
    for (;;) {
        const char *key = NULL;
        size_t key_len = 0;
        int child;
        skip_ws(ps);
        if (is_object) {
            if (parse_string_raw(ps, &key, &key_len) < 0) {
                return -1;
            }
            skip_ws(ps);
            if (*ps->p++ != ':') {
                ps->err = "expected ':'";
                return -1;
            }
        }
        child = parse_value(ps, depth + 1);
        if (child < 0) {
            return -1;
        }
        ps->pool[child].key = key;
        ps->pool[child].key_len = key_len;
        if (last < 0) {
            ps->pool[node].first_child = child;
        } else {
            ps->pool[last].next = child;
        }
        last = child;
        skip_ws(ps);
        if (*ps->p == ',') {
            ps->p++;
            continue;
        }
        if (*ps->p == close) {
            ps->p++;
            return node;
        }
        ps->err = "expected ',' or a closing bracket";
        return -1;
    }
}

static int parse_value(parser *ps, int depth)
{
    int node;
    skip_ws(ps);
    if (depth > 32) {
        ps->err = "nested too deeply";
        return -1;
    }
    if (*ps->p == '{' || *ps->p == '[') {
        return parse_container(ps, depth, *ps->p == '{');
    }
    if (*ps->p == '"') {
        node = new_node(ps, JSON_STRING);
        if (node < 0 || parse_string_raw(ps, &ps->pool[node].str, &ps->pool[node].len) < 0) {
            return -1;
        }
        return node;
    }
    if (strncmp(ps->p, "true", 4) == 0 || strncmp(ps->p, "false", 5) == 0) {
        node = new_node(ps, JSON_BOOL);
        if (node < 0) {
            return -1;
        }
        ps->pool[node].number = (*ps->p == 't');
        ps->p += (*ps->p == 't') ? 4 : 5;
        return node;
    }
    if (strncmp(ps->p, "null", 4) == 0) {
        ps->p += 4;
        return new_node(ps, JSON_NULL);
    }
    if (*ps->p == '-' || (*ps->p >= '0' && *ps->p <= '9')) {
        char *end;
        node = new_node(ps, JSON_NUMBER);
        if (node < 0) {
            return -1;
        }
        ps->pool[node].number = strtol(ps->p, &end, 10);
        ps->p = end;
        return node;
    }
    ps->err = "unexpected character";
    return -1;
}

int json_parse(const char *text, json_node *pool, int pool_size, const char **err)
{
    parser ps;
    int root;
    ps.p = text;
    ps.pool = pool;
    ps.size = pool_size;
    ps.used = 0;
    ps.err = NULL;
    root = parse_value(&ps, 0);
    if (root >= 0) {
        skip_ws(&ps);
        if (*ps.p != '\0') {
            ps.err = "trailing characters";
            root = -1;
        }
    }
    *err = ps.err;
    return root;
}

int json_get(const json_node *pool, int object, const char *key)
{
    int child;
    size_t n = strlen(key);
    if (object < 0 || pool[object].kind != JSON_OBJECT) {
        return -1;
    }
    for (child = pool[object].first_child; child >= 0; child = pool[child].next) {
        if (pool[child].key_len == n && strncmp(pool[child].key, key, n) == 0) {
            return child;
        }
    }
    return -1;
}
