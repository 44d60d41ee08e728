"""Compiled (numba) kernels of the per-frame semantic update: eq. (4) with the concentration cap, fused.

``fusion.integrate`` finds, for every pixel sample of a frame, the grid row of the voxel it reaches
(negative: none). The numpy reference then sorts the samples by voxel, averages their evidence per voxel and
reads, updates and writes each voxel's k beta values in separate passes (``fusion.integrate.
semantic_update_numpy``, through ``inference.dirichlet.add_class_shares`` / ``add_vision_evidence``). These
kernels do the same without sorting: the samples are grouped by a counting sort in two levels (by the
frame's block, ``block_slot`` numbering the frame's blocks in buffer order, then by voxel within the block),
and each observed voxel's k values are read and written once, in memory order, in place in the grid's own
memory; the voxel's majority instance (the segments' input) comes from the same grouping. Per voxel v with
samples S_v (seed paper eq. 4 and the preset's cap, as ``inference.dirichlet.add_vision_evidence`` documents
it):

    e_v = mean over s in S_v of the sample's evidence (one-hot label or normalised probabilities)
    beta_v <- beta_v (initial_beta if v has no evidence yet) + w e_v
    beta_v <- beta_v * min(1, cap / sum(beta_v)),   then floored at ``floor`` (float32's smallest normal)

The samples' grid rows come from a dense table of the frame's blocks (``voxel_rows``), and the voxels'
segments are fused in place as well (``segment_roots``, ``fuse_segment_labels``: the compiled
``fusion.segments.fuse_majority`` around the numpy ``Segments.associate``; 46 -> 18 ms a frame on the room's
frames at pixel stride 1). Sums run in sample order, as the reference's do; the cap's row sum is sequential
here and BLAS's there, so results agree to float32 rounding (tests compare them on random frames). Compiled
once and cached on disk (``cache=True``); ``nogil`` lets the pipeline's reader and segmenter threads run
meanwhile.
"""
from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

NO_CAP = np.float32(np.inf)
"""The cap passed when the preset has none."""
PREFETCH_AHEAD = 8
"""How many voxels ahead the update loops ask the CPU for a voxel's k values (both cache lines a row of 15
float32 spans). The rows are scattered over the frame's blocks, so each waited on memory in turn: on room
frames (213k voxels) the update of rows in the grid took 44 ms against 21 ms on the same rows packed
together; touching rows in that pattern, 15.5 ms without prefetching, 11.1 ms fetching each row's first
line 8 ahead, 7.8 ms fetching both (12 ahead: 8.0 ms)."""


@intrinsic
def _prefetch(typingctx, arr, row, col):  # pragma: no cover - compiled
    """Ask the CPU to fetch the cache line of ``arr[row, col]`` (2-D C-contiguous), for writing: LLVM's
    ``prefetch`` hint, which changes no value."""
    sig = types.void(arr, row, col)

    def codegen(context, builder, signature, args):
        aryty, rowty, colty = signature.args
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer2(
            context, builder, data=ary.data, shape=cgutils.unpack_tuple(builder, ary.shape),
            strides=cgutils.unpack_tuple(builder, ary.strides), layout=aryty.layout,
            inds=[context.cast(builder, args[1], rowty, types.intp), context.cast(builder, args[2], colty, types.intp)],
            wraparound=False)
        i8p, i32 = ir.IntType(8).as_pointer(), ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        builder.call(fn, [builder.bitcast(ptr, i8p), ir.Constant(i32, 1), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, nogil=True)
def _fetch_ahead(beta, vrows, i):  # pragma: no cover - compiled
    """Prefetch the row of the voxel ``PREFETCH_AHEAD`` after the i-th of ``vrows``."""
    j = i + PREFETCH_AHEAD
    if j < vrows.shape[0]:
        _prefetch(beta, vrows[j], 0)
        _prefetch(beta, vrows[j], beta.shape[1] - 1)


@njit(cache=True, nogil=True)
def _group(rows, keep, block_slot, r3):  # pragma: no cover - compiled
    """Group the samples by voxel without sorting. Sample s (j-major over the band) is of pixel
    s % len(keep); samples with a negative row or ``keep`` false at their pixel are left out. Returns (the
    voxels' grid rows, in memory order when ``block_slot`` numbers the frame's blocks in buffer order (-1:
    not the frame's); start (u + 1,); members: the pixel of each sample, grouped by voxel, each voxel's in
    sample order).

    A counting sort in two levels, by block and then by voxel within the block, so every table it counts
    in stays in cache, and the update then reads and writes the grid in memory order. One shift per sample
    (one integer division where r3 is not a power of two; the rest are table look-ups: divisions cost tens
    of cycles)."""
    n = rows.shape[0]
    period = keep.shape[0]
    shift = 0
    while (1 << shift) < r3:
        shift += 1
    pow2 = (1 << shift) == r3  # Open3D's usual 8^3: the block is a shift away, not a division
    m = 0
    for b in range(block_slot.shape[0]):
        m = max(m, block_slot[b] + 1)
    block = np.empty(n, dtype=np.int32)
    local = np.empty(n, dtype=np.int32)
    pixel = np.empty(n, dtype=np.int32)
    bstart = np.zeros(m + 1, dtype=np.int64)
    p = 0
    for s in range(n):
        r = rows[s]
        pixel[s] = p
        ok = r >= 0 and keep[p]
        p += 1
        if p == period:
            p = 0
        if not ok:
            block[s] = -1
            continue
        q = r >> shift if pow2 else r // r3
        j = block_slot[q]
        block[s] = j
        local[s] = r - q * r3
        bstart[j + 1] += 1
    for j in range(m):
        bstart[j + 1] += bstart[j]
    total = bstart[m]
    by_local = np.empty(total, dtype=np.int32)  # the samples' voxel in the block and pixel, by block
    by_pixel = np.empty(total, dtype=np.int32)
    fill = bstart[:m].copy()
    for s in range(n):
        j = block[s]
        if j >= 0:
            by_local[fill[j]] = local[s]
            by_pixel[fill[j]] = pixel[s]
            fill[j] += 1
    buffer_of = np.empty(m, dtype=np.int64)
    for b in range(block_slot.shape[0]):
        if block_slot[b] >= 0:
            buffer_of[block_slot[b]] = b
    vrows = np.empty(total, dtype=np.int64)
    start = np.empty(total + 1, dtype=np.int64)
    members = np.empty(total, dtype=np.int32)
    count = np.zeros(r3, dtype=np.int64)
    u = 0
    for j in range(m):
        a, b = bstart[j], bstart[j + 1]
        if a == b:
            continue
        for t in range(a, b):
            count[by_local[t]] += 1
        at = a
        for v in range(r3):  # voxels of the block in memory order; count becomes each one's fill position
            c = count[v]
            if c:
                start[u] = at
                vrows[u] = buffer_of[j] * r3 + v
                count[v] = at
                at += c
                u += 1
        for t in range(a, b):
            v = by_local[t]
            members[count[v]] = by_pixel[t]
            count[v] += 1
        for t in range(a, b):
            count[by_local[t]] = 0
    start[u] = total
    return vrows[:u], start[:u + 1], members


@njit(cache=True, nogil=True)
def _update(beta, acc, row, initial, cap, floor):  # pragma: no cover - compiled
    """One voxel: beta[row] <- floor(cap((beta[row] or initial) + acc)), ``acc`` the frame's evidence times
    its weight; reads and writes its k values once."""
    k = beta.shape[1]
    b = beta[row]
    src = initial if not b[0] > 0 else b
    total = np.float32(0.0)
    for c in range(k):
        acc[c] += src[c]
        total += acc[c]
    scale = np.float32(1.0)
    if total > cap:
        scale = cap / total
    for c in range(k):
        x = acc[c] * scale
        b[c] = x if x > floor else floor


@njit(cache=True, nogil=True)
def _root(parent, s):  # pragma: no cover - compiled
    """The root of segment ``s`` in the union-find ``parent`` table (``Segments.resolve`` for one id)."""
    while parent[s] != s:
        s = parent[s]
    return s


@njit(cache=True, nogil=True)
def _majority(members, a, b, instance):  # pragma: no cover - compiled
    """The instance id (> 0) most of the pixels members[a:b] carry (ties: the smallest id); 0 if none."""
    best, best_n = 0, 0
    for j in range(a, b):
        x = instance[members[j]]
        if x <= 0:
            continue
        cnt = 0
        for q in range(a, b):
            cnt += instance[members[q]] == x
        if cnt > best_n or (cnt == best_n and x < best):
            best, best_n = x, cnt
    return best


@njit(cache=True, nogil=True)
def update_labels(beta, rows, labels, instance, block_slot, r3, initial, weight, cap,
                  floor):  # pragma: no cover - compiled
    """Label samples: sample s has grid row ``rows[s]`` (negative: none) and label ``labels[s % len(labels)]``
    (< k); each voxel gets the share of each label among its samples as evidence. ``instance`` (per pixel
    like ``labels``, or empty) gives each voxel the instance most of its samples carry. Returns (the voxels'
    grid rows, their instance ids: 0 = none)."""
    k = beta.shape[1]
    keep = np.ones(labels.shape[0], dtype=np.bool_)
    vrows, start, members = _group(rows, keep, block_slot, r3)
    u = vrows.shape[0]
    acc = np.empty(k, dtype=np.float32)
    inst = np.zeros(u if instance.shape[0] else 0, dtype=np.int64)
    for i in range(u):
        _fetch_ahead(beta, vrows, i)
        a, b = start[i], start[i + 1]
        acc[:] = 0
        share = weight / np.float32(b - a)  # each sample's part of the frame's weight
        for j in range(a, b):
            acc[labels[members[j]]] += share
        _update(beta, acc, vrows[i], initial, cap, floor)
        if instance.shape[0]:
            inst[i] = _majority(members, a, b, instance)
    return vrows, inst


@njit(cache=True, nogil=True)
def update_probs(beta, rows, probs, pixel_of, instance, block_slot, r3, initial, weight, cap,
                 floor):  # pragma: no cover - compiled
    """Probability samples: sample s reads row ``pixel_of[s % len(pixel_of)]`` of ``probs`` (pixels, k); a
    row summing to 0 gives no evidence, one not summing to 1 (within 1e-6) is normalised. Each voxel gets the
    mean of its samples' rows. Returns (the voxels' grid rows, their instance ids as in ``update_labels``,
    pixels with evidence)."""
    k = beta.shape[1]
    n_pixels = pixel_of.shape[0]
    norm = np.empty(n_pixels, dtype=np.float32)
    keep = np.empty(n_pixels, dtype=np.bool_)
    used = 0
    for p in range(n_pixels):
        t = np.float32(0.0)
        for c in range(k):
            t += probs[pixel_of[p], c]
        keep[p] = t > 0
        norm[p] = np.float32(1.0) if abs(t - 1) <= 1e-6 else t
        used += keep[p]
    vrows, start, members = _group(rows, keep, block_slot, r3)
    u = vrows.shape[0]
    acc = np.empty(k, dtype=np.float32)
    inst = np.zeros(u if instance.shape[0] else 0, dtype=np.int64)
    for i in range(u):
        _fetch_ahead(beta, vrows, i)
        a, b = start[i], start[i + 1]
        acc[:] = 0
        for j in range(a, b):
            p = members[j]
            src = pixel_of[p]
            t = norm[p]
            for c in range(k):
                acc[c] += probs[src, c] / t
        share = weight / np.float32(b - a)
        for c in range(k):
            acc[c] *= share
        _update(beta, acc, vrows[i], initial, cap, floor)
        if instance.shape[0]:
            inst[i] = _majority(members, a, b, instance)
    return vrows, inst, used


@njit(cache=True, nogil=True)
def point_beliefs(points, voxel_size, res, table, lo, dims, beta, segment, parent, initial,
                  evidence_floor):  # pragma: no cover - compiled
    """The point query's vision part (``fusion.query._corner_beliefs`` without touch evidence) in one pass
    over points (n, 3) float64: each point's 8 corner voxels, their trilinear weights and their grid rows
    (through ``table``, the buffer index of every block of the box ``lo`` + [0, dims) of block coordinates,
    -1 where none is allocated; a block outside the box is not allocated), then their ``beta`` (rows, k) and
    ``segment`` (rows, 2), read in place. Returns (class probabilities (n, k) float64, observed (n,), the
    root segment (resolved through ``parent``) of the nearest corner that has one (n,), 0 if none).

    Corners and weights as ``fusion.query.cells``: g = p / voxel_size, base = floor(g), corner c = base +
    offset_c (x fastest), t_c = prod over axes of (g - base) or 1 - (g - base). Per corner: beta_c
    (``initial`` where it has no evidence), has_c. A point with any evidence weighs its corners by
    max(t_c, evidence_floor) * has_c * sum(beta_c), one without by t_c; the weights are renormalised and
    probs = sum_c w_c beta_c / sum(beta_c), as the numpy reference does (its float32 row sums are BLAS's or
    numpy's pairwise ones, these sequential: results agree to float32 rounding)."""
    n = points.shape[0]
    k = beta.shape[1]
    r3 = res * res * res
    probs = np.zeros((n, k))
    observed = np.zeros(n, dtype=np.bool_)
    nearest = np.zeros(n, dtype=np.int64)
    t = np.empty(8)
    total = np.empty(8, dtype=np.float32)
    has = np.empty(8, dtype=np.bool_)
    rows = np.empty(8, dtype=np.int64)
    # Per axis and corner bit: the corner's block (relative to lo), its place in the block and its factor,
    # found once a point (one floor division an axis instead of one per corner and axis, the kernel's cost).
    block = np.empty((3, 2), dtype=np.int64)
    place = np.empty((3, 2), dtype=np.int64)
    factor = np.empty((3, 2))
    stride = np.array([1, res, res * res], dtype=np.int64)
    init_total = np.float32(0.0)
    for c in range(k):
        init_total += initial[c]
    for i in range(n):
        for ax in range(3):
            g = points[i, ax] / voxel_size
            v = np.int64(np.floor(g))
            f = g - v
            blk = v // res  # floor division, as numpy's for negative coordinates
            block[ax, 0], place[ax, 0], factor[ax, 0] = blk - lo[ax], v - blk * res, 1.0 - f
            if place[ax, 0] + 1 < res:
                block[ax, 1], place[ax, 1] = block[ax, 0], place[ax, 0] + 1
            else:
                block[ax, 1], place[ax, 1] = block[ax, 0] + 1, 0
            factor[ax, 1] = f
        any_has = False
        best, best_score = 0, -1.0
        for c in range(8):
            w = 1.0
            cell = np.int64(0)
            local = np.int64(0)
            inside = True
            for ax in range(3):
                bit = (c >> ax) & 1
                w *= factor[ax, bit]
                b = block[ax, bit]
                inside = inside and 0 <= b < dims[ax]
                cell = cell * dims[ax] + b
                local += place[ax, bit] * stride[ax]
            t[c] = w
            row = -1
            if inside and table[cell] >= 0:
                row = table[cell] * r3 + local
            rows[c] = row
            s = 0
            has[c] = False
            if row >= 0:
                has[c] = beta[row, 0] > 0
                s = _root(parent, np.int64(segment[row, 0]))
            if has[c]:
                acc = np.float32(0.0)
                for j in range(k):
                    acc += beta[row, j]
                total[c] = acc
                any_has = True
            else:
                total[c] = init_total
            score = t[c] + (1.0 if s > 0 else 0.0)
            if score > best_score:
                best, best_score = s, score
        nearest[i] = best
        observed[i] = any_has
        wsum = 0.0
        for c in range(8):
            if any_has:
                t[c] = max(t[c], evidence_floor) * total[c] if has[c] else 0.0
            wsum += t[c]
        for c in range(8):
            w = t[c] / wsum
            if w == 0.0:
                continue
            row = rows[c]
            for j in range(k):
                b = beta[row, j] if has[c] else initial[j]
                probs[i, j] += w * (b / total[c])
    return probs, observed, nearest


@njit(cache=True, nogil=True)
def voxel_tallies(beta, segment, weight, parent, blocks, r3, initial):  # pragma: no cover - compiled
    """One pass over the voxels of the blocks ``blocks`` (buffer indices) of a map no drag has touched, for
    its summary: (voxels with class evidence per most likely class (k,) (``fusion.outputs.voxel_counts``);
    per root segment s (resolved through ``parent``), over its observed voxels (weight > 0): voxel count
    (S,), votes (S, k) for each voxel's most likely class, summed class probabilities (S, k) float64, eq. (5)
    with ``initial`` for a voxel without evidence (``fusion.segments.segment_summary``)). Ties go to the
    lowest class, as numpy's argmax."""
    k = beta.shape[1]
    n_seg = parent.shape[0]
    by_class = np.zeros(k, dtype=np.int64)
    counts = np.zeros(n_seg, dtype=np.int64)
    votes = np.zeros((n_seg, k), dtype=np.int64)
    mass = np.zeros((n_seg, k))
    init_total = 0.0
    for c in range(k):
        init_total += initial[c]
    for b in blocks:
        for row in range(b * r3, (b + 1) * r3):
            has = beta[row, 0] > 0
            top_b, best_b = 0, -1.0
            total = 0.0
            if has:
                for c in range(k):
                    total += beta[row, c]
                    if beta[row, c] > best_b:
                        top_b, best_b = c, beta[row, c]
                by_class[top_b] += 1
            s = np.int64(segment[row, 0])
            if s <= 0 or not weight[row, 0] > 0:
                continue
            s = _root(parent, s)
            counts[s] += 1
            top, best = 0, -1.0
            for c in range(k):
                p = (beta[row, c] / total) if has else initial[c] / init_total
                mass[s, c] += p
                if p > best:
                    top, best = c, p
            votes[s, top] += 1
    return by_class, counts, votes, mass


# -- the voxels' segments (``fusion.segments.fuse_majority``, compiled) ------------------------------------

@njit(cache=True, nogil=True)
def segment_roots(segment, vrows, parent):  # pragma: no cover - compiled
    """The root segment (``Segments.resolve``) of the segment id stored at each grid row ``vrows``."""
    out = np.empty(vrows.shape[0], dtype=np.int64)
    for i in range(vrows.shape[0]):
        out[i] = _root(parent, np.int64(segment[vrows[i], 0]))
    return out


@njit(cache=True, nogil=True)
def fuse_segment_labels(segment, vrows, current, vinst, lookup, max_confidence):  # pragma: no cover - compiled
    """``fusion.segments.fuse_label`` in place for the voxels at ``vrows`` (root segments ``current``) whose
    frame instance ``vinst`` maps to a segment (``lookup[vinst] > 0``): the same id (or none yet) raises the
    confidence by one up to ``max_confidence``, another lowers it by one and at zero the voxel takes the
    new id with confidence one. Returns the voxels relabelled."""
    n = 0
    for i in range(vrows.shape[0]):
        new = lookup[vinst[i]]
        if new <= 0:
            continue
        row, stored = vrows[i], current[i]
        conf = segment[row, 1]
        same = stored == new or stored == 0
        conf = min(conf + np.float32(1.0), max_confidence) if same else conf - np.float32(1.0)
        switch = conf <= 0
        segment[row, 0] = np.float32(new if same or switch else stored)
        segment[row, 1] = np.float32(1.0) if switch else conf
        n += 1
    return n


@njit(cache=True, nogil=True)
def voxel_rows(voxels, table, low, dims, res):  # pragma: no cover - compiled
    """``fusion.integrate._voxel_rows`` by its dense table: the grid row of each integer voxel (3, n), from
    ``table`` (the row of each block's first voxel, -res^3 where the frame has no block) over the box of
    blocks from ``low`` with ``dims`` that holds every voxel's block."""
    n = voxels.shape[1]
    out = np.empty(n, dtype=table.dtype)
    shift = 0
    while (1 << shift) < res:
        shift += 1
    if (1 << shift) == res:  # Open3D's usual 8: an arithmetic shift floors as // does, a mask gives the rest
        mask = res - 1
        for i in range(n):
            x, y, z = voxels[0, i], voxels[1, i], voxels[2, i]
            cell = (((x >> shift) - low[0]) * dims[1] + ((y >> shift) - low[1])) * dims[2] + ((z >> shift) - low[2])
            out[i] = table[cell] + (x & mask) + ((y & mask) << shift) + ((z & mask) << (2 * shift))
        return out
    for i in range(n):
        x, y, z = voxels[0, i], voxels[1, i], voxels[2, i]
        bx, by, bz = x // res, y // res, z // res
        cell = ((bx - low[0]) * dims[1] + (by - low[1])) * dims[2] + (bz - low[2])
        out[i] = table[cell] + (x - bx * res) + res * (y - by * res) + res * res * (z - bz * res)
    return out


# -- saving a map (``fusion.store``): the used rows of an attribute, read in place ---------------------------

@njit(cache=True, nogil=True)
def used_rows(rows, blocks, r3):  # pragma: no cover - compiled
    """(len(blocks) * r3,) bool: whether each voxel of the blocks (buffer indices, in order; voxels in Open3D's
    local order) has a row of ``rows`` (N, channels) that is not all zeros (numpy's ``any``: NaN counts)."""
    ch = rows.shape[1]
    out = np.zeros(blocks.shape[0] * r3, dtype=np.bool_)
    for i in range(blocks.shape[0]):
        first = blocks[i] * r3
        for v in range(r3):
            for c in range(ch):
                if rows[first + v, c] != 0:
                    out[i * r3 + v] = True
                    break
    return out


@njit(cache=True, nogil=True)
def gather_rows(rows, blocks, r3, used):  # pragma: no cover - compiled
    """(used.sum(), channels) copy of the rows of ``rows`` of the blocks' voxels that ``used`` (as
    ``used_rows`` gives it) marks, in that order."""
    ch = rows.shape[1]
    out = np.empty((np.count_nonzero(used), ch), dtype=rows.dtype)
    at = 0
    for i in range(blocks.shape[0]):
        first = blocks[i] * r3
        for v in range(r3):
            if used[i * r3 + v]:
                for c in range(ch):
                    out[at, c] = rows[first + v, c]
                at += 1
    return out


# -- label accuracy (``fusion.evaluation``): vertices seen by a kept view -----------------------------------

@njit(cache=True, nogil=True)
def view_truth(vertices, todo, T, K, depth, labels, instances, tolerance, unknown, label_out,
               inst_out):  # pragma: no cover - compiled
    """``fusion.evaluation.GroundTruthViews._truth`` for one kept view, in place: each vertex still ``todo``
    is moved into the camera (x_c = R^T (v - t), T = [R t] camera-to-world), projected with ``K`` to the
    nearest pixel (u, r) = (rint(fx x / z + cx), rint(fy y / z + cy)); seen where z > 0, the pixel lies in the
    image, its ``depth`` is positive and within ``tolerance`` of z and its label is not ``unknown``: the vertex
    takes the pixel's label (and instance, where ``instances`` has rows) and is no longer todo."""
    h, w = labels.shape
    with_instances = instances.shape[0] > 0
    for i in range(vertices.shape[0]):
        if not todo[i]:
            continue
        d0 = np.float64(vertices[i, 0]) - T[0, 3]
        d1 = np.float64(vertices[i, 1]) - T[1, 3]
        d2 = np.float64(vertices[i, 2]) - T[2, 3]
        x = d0 * T[0, 0] + d1 * T[1, 0] + d2 * T[2, 0]
        y = d0 * T[0, 1] + d1 * T[1, 1] + d2 * T[2, 1]
        z = d0 * T[0, 2] + d1 * T[1, 2] + d2 * T[2, 2]
        if not z > 0:
            continue
        u = np.rint(K[0, 0] * x / z + K[0, 2])
        r = np.rint(K[1, 1] * y / z + K[1, 2])
        if not (0 <= u < w and 0 <= r < h):
            continue
        ui, ri = np.int64(u), np.int64(r)
        d = np.float64(depth[ri, ui])
        if d > 0 and abs(d - z) < tolerance and labels[ri, ui] != unknown:
            label_out[i] = labels[ri, ui]
            if with_instances:
                inst_out[i] = instances[ri, ui]
            todo[i] = False
