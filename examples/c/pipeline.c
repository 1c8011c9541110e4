/*
 * voxkin from C: read PLY frames, solve each with NSS, build the common
 * model and motion, write a BVH. Also exercises the error path.
 *
 * Build (after `cargo build --release`):
 *   cc -std=c99 -Wall -Wextra -Werror -Iinclude examples/c/pipeline.c \
 *      target/release/libvoxkin.a -lm -lpthread -ldl -o pipeline
 * Run:
 *   ./pipeline out.bvh frame_0000.ply frame_0001.ply ...
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "voxkin.h"

static int fail(const char *what, voxkin_status status) {
    char msg[512];
    voxkin_last_error(msg, sizeof msg);
    fprintf(stderr, "%s failed (status %d): %s\n", what, (int)status, msg);
    return 1;
}

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s OUT.bvh FRAME.ply...\n", argv[0]);
        return 2;
    }
    printf("voxkin %s\n", voxkin_version());

    /* The error path: NULL out-pointer, then a readable message. */
    voxkin_status st = voxkin_solver_new(NULL);
    char msg[256];
    size_t n = voxkin_last_error(msg, sizeof msg);
    if (st != VOXKIN_STATUS_NULL_POINTER || n == 0 || strstr(msg, "out") == NULL) {
        fprintf(stderr, "expected a NULL-pointer error, got %d '%s'\n", (int)st, msg);
        return 1;
    }
    voxkin_solver_free(NULL); /* a no-op */

    voxkin_solver *solver = NULL;
    if ((st = voxkin_solver_new(&solver)) != VOXKIN_STATUS_OK) return fail("voxkin_solver_new", st);
    if (voxkin_solver_set_option(solver, "shells", "1") != VOXKIN_STATUS_INVALID_ARGUMENT) {
        fprintf(stderr, "shells=1 must be refused\n");
        return 1;
    }
    if ((st = voxkin_solver_set_option(solver, "landmarks", "auto")) != VOXKIN_STATUS_OK) return fail("set_option", st);

    voxkin_sequence *seq = NULL;
    if ((st = voxkin_sequence_new(30.0, 6.0, &seq)) != VOXKIN_STATUS_OK) return fail("voxkin_sequence_new", st);

    for (int i = 2; i < argc; i++) {
        voxkin_volume *vol = NULL;
        if ((st = voxkin_volume_read_ply(argv[i], 0.0, &vol)) != VOXKIN_STATUS_OK) return fail(argv[i], st);
        voxkin_frame *frame = NULL;
        st = voxkin_solver_solve(solver, vol, &frame);
        if (st == VOXKIN_STATUS_OK) {
            size_t nodes = voxkin_frame_node_count(frame);
            double *xyz = malloc(3 * nodes * sizeof *xyz);
            int64_t *parents = malloc(nodes * sizeof *parents);
            if (!xyz || !parents) return 1;
            if ((st = voxkin_frame_nodes(frame, xyz, parents, nodes)) != VOXKIN_STATUS_OK) return fail("voxkin_frame_nodes", st);
            printf("%s: %zu voxels, %zu leaves, root at (%.0f, %.0f, %.0f) mm\n", argv[i], voxkin_volume_len(vol),
                   voxkin_frame_leaf_count(frame), xyz[0], xyz[1], xyz[2]);
            free(xyz);
            free(parents);
        }
        /* An unsolved frame (NULL) is interpolated and flagged. */
        if ((st = voxkin_sequence_push(seq, frame)) != VOXKIN_STATUS_OK) return fail("voxkin_sequence_push", st);
        voxkin_frame_free(frame);
        voxkin_volume_free(vol);
    }
    if ((st = voxkin_sequence_write_bvh(seq, argv[1], 1.0)) != VOXKIN_STATUS_OK) return fail("voxkin_sequence_write_bvh", st);
    printf("wrote %s (%zu frames)\n", argv[1], voxkin_sequence_frame_count(seq));
    voxkin_sequence_free(seq);
    voxkin_solver_free(solver);
    return 0;
}
