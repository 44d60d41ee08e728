"""Compiled (numba) kernels of the per-frame semantic update: eq. (4) with the concentration cap, fused.

``fusion.integrate`` finds, for every pixel sample of a frame, the grid row of the voxel it reaches
(negative: none). The numpy reference then sorts the samples by voxel, averages their evidence per voxel and
reads, updates and writes each voxel's k beta values in separate passes (``fusion.integrate.
semantic_update_numpy``, through ``inference.dirichlet.add_class_shares`` / ``add_vision_evidence``). These
kernels do the same without sorting: ``frame_blocks`` groups the samples by the frame's block (a counting
sort, ``block_slot`` numbering the frame's blocks in buffer order), and ``update_label_blocks`` /
``update_prob_blocks`` take a run of blocks each, group its samples by voxel (a counting sort within the
block) and read and write each observed voxel's k values once, in memory order, in place in the grid's own
memory; the voxel's majority instance (the segments' input) comes from the same grouping. Blocks hold
disjoint voxels, so ``fusion.integrate`` runs the runs of blocks in threads (``split_blocks``) and the map
does not depend on how many. Per voxel v with samples S_v (seed paper eq. 4 and the preset's cap, as
``inference.dirichlet.add_vision_evidence`` documents it):

    e_v = mean over s in S_v of the sample's evidence (one-hot label or normalised probabilities)
    beta_v <- beta_v (initial_beta if v has no evidence yet) + w e_v
    beta_v <- beta_v * min(1, cap / sum(beta_v)),   then floored at ``floor`` (float32's smallest normal)

The samples' grid rows come from a dense table of the frame's blocks (``voxel_rows``), and the voxels'
segments are fused in place as well (``segment_roots``, ``fuse_segment_labels``: the compiled
``fusion.segments.fuse_majority`` around the numpy ``Segments.associate``; 46 -> 18 ms a frame on the room's
frames at pixel stride 1). On the room's 640x480 frames (up to 304k samples, 215k voxels) the grouping and
update take 19-20 ms a frame with labels and 26 ms with probabilities, in two threads (22 and 41 ms in one
pass over the frame's voxels: the threads share the memory the update waits on). Sums run in sample order, as
the reference's do; the cap's row sum is sequential here and BLAS's there, so results agree to float32
rounding (tests compare them on random frames). Compiled once and cached on disk (``cache=True``); ``nogil``
lets the pipeline's reader and segmenter threads run meanwhile.

The sections after it compile other hot paths, each against its reference: the point query, the segments,
saving a map, label accuracy, the picture's clustering (numpy references in their modules), and two of
Open3D's own steps, reproduced with Open3D's float32 arithmetic and compared with Open3D bit for bit: marching
cubes (``marching_cubes``, for ``fusion.marching``) and the TSDF and colour integration (``integrate_tsdf``).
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
"""How many voxels (and, summing probabilities, samples) ahead the update loops ask the CPU for a voxel's k
values (both cache lines a row of 15 float32 spans; a sample's row of the probability image). The rows are
scattered over the frame's blocks, so each waited on memory in turn: on room frames (213k voxels) the update
of rows in the grid took 44 ms against 21 ms on the same rows packed together; touching rows in that pattern,
15.5 ms without prefetching, 11.1 ms fetching each row's first line 8 ahead, 7.8 ms fetching both (12 ahead:
8.0 ms)."""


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


@njit(cache=True, nogil=True, inline="always")
def _fetch_row(arr, row):  # pragma: no cover - compiled
    """Prefetch both cache lines the k values of ``arr[row]`` span (k float32: 60 bytes at k = 15)."""
    _prefetch(arr, row, 0)
    _prefetch(arr, row, arr.shape[1] - 1)


@njit(cache=True, nogil=True, inline="always")
def _local(r, r3, mask):  # pragma: no cover - compiled
    """The voxel of grid row ``r`` within its block: a mask where r3 is a power of two (``mask`` = r3 - 1;
    an integer division costs tens of cycles), else the remainder (``mask`` = -1)."""
    return r & mask if mask >= 0 else r % r3


@njit(cache=True, nogil=True, inline="always")
def _pixel(s, period):  # pragma: no cover - compiled
    """The pixel of sample ``s`` (j-major over the band: s % period), without a division in a band of one."""
    return s if s < period else s % period


@njit(cache=True, nogil=True)
def frame_blocks(rows, keep, block_slot, r3):  # pragma: no cover - compiled
    """The frame's samples grouped by block, a counting sort: sample s (j-major over the band) is of pixel
    s % len(keep) and is left out where its row is negative or ``keep`` is false at its pixel. Returns
    (bstart (m + 1,): block j's samples are order[bstart[j]:bstart[j + 1]], in sample order; order; the
    buffer index of each block j), the blocks numbered by ``block_slot`` (buffer index -> j in buffer order,
    -1: not the frame's)."""
    n = rows.shape[0]
    period = keep.shape[0]
    shift = 0
    while (1 << shift) < r3:
        shift += 1
    pow2 = (1 << shift) == r3  # Open3D's usual 8^3: the block is a shift away, not a division
    m = 0
    for b in range(block_slot.shape[0]):
        m = max(m, block_slot[b] + 1)
    slot = np.empty(n, dtype=np.int32)
    bstart = np.zeros(m + 1, dtype=np.int64)
    p = 0
    for s in range(n):
        r = rows[s]
        j = -1
        if r >= 0 and keep[p]:
            j = block_slot[r >> shift if pow2 else r // r3]
            bstart[j + 1] += 1
        slot[s] = j
        p += 1
        if p == period:
            p = 0
    for j in range(m):
        bstart[j + 1] += bstart[j]
    order = np.empty(bstart[m], dtype=np.int32)
    fill = bstart[:m].copy()
    for s in range(n):
        j = slot[s]
        if j >= 0:
            order[fill[j]] = s
            fill[j] += 1
    buffer_of = np.empty(m, dtype=np.int64)
    for b in range(block_slot.shape[0]):
        if block_slot[b] >= 0:
            buffer_of[block_slot[b]] = b
    return bstart, order, buffer_of


@njit(cache=True, nogil=True)
def split_blocks(bstart, parts):  # pragma: no cover - compiled
    """(parts + 1,) block boundaries cutting the frame's blocks into ``parts`` runs of about as many samples."""
    m = bstart.shape[0] - 1
    cut = np.empty(parts + 1, dtype=np.int64)
    cut[0] = 0
    j = 0
    for c in range(1, parts):
        goal = bstart[m] * c // parts
        while j < m and bstart[j] < goal:
            j += 1
        cut[c] = j
    cut[parts] = m
    return cut


@njit(cache=True, nogil=True)
def _group_blocks(rows, order, bstart, buffer_of, lo, hi, r3, vrows, vbeg, members, nvox):  # pragma: no cover
    """Group the samples of blocks lo..hi-1 by voxel, a counting sort within each block (its table of r3
    counts stays in cache): block j's i-th voxel in memory order gets grid row vrows[bstart[j] + i] and the
    samples members[vbeg[bstart[j] + i]:vbeg[bstart[j] + i + 1]] (in sample order); nvox[j] voxels."""
    mask = r3 - 1 if r3 & (r3 - 1) == 0 else -1
    count = np.zeros(r3, dtype=np.int64)
    for j in range(lo, hi):
        a, b = bstart[j], bstart[j + 1]
        for t in range(a, b):
            count[_local(rows[order[t]], r3, mask)] += 1
        base = buffer_of[j] * r3
        at, nv = a, 0
        for v in range(r3 if b > a else 0):  # the block's voxels in memory order; count becomes fill positions
            c = count[v]
            if c:
                vrows[a + nv] = base + v
                vbeg[a + nv] = at
                count[v] = at
                at += c
                nv += 1
        vbeg[a + nv] = b
        for t in range(a, b):
            s = order[t]
            v = _local(rows[s], r3, mask)
            members[count[v]] = s
            count[v] += 1
        for i in range(nv):
            count[vrows[a + i] - base] = 0
        nvox[j] = nv


@njit(cache=True, nogil=True, inline="always")
def _update_row(beta, row, acc, initial, cap, floor):  # pragma: no cover - compiled
    """One voxel: beta[row] <- floor(cap((beta[row] or initial) + acc)), ``acc`` the frame's evidence times
    its weight (overwritten); reads and writes its k values once."""
    k = beta.shape[1]
    fresh = not beta[row, 0] > 0
    total = np.float32(0.0)
    for c in range(k):
        x = acc[c] + (initial[c] if fresh else beta[row, c])
        acc[c] = x
        total += x
    scale = np.float32(1.0)
    if total > cap:
        scale = cap / total
    for c in range(k):
        x = acc[c] * scale
        beta[row, c] = x if x > floor else floor


@njit(cache=True, nogil=True, inline="always")
def _majority(members, a, b, instance, period):  # pragma: no cover - compiled
    """The instance id (> 0) most of the samples members[a:b] carry at their pixels (ties: the smallest id);
    0 if none."""
    best, best_n = 0, 0
    for j in range(a, b):
        x = instance[_pixel(members[j], period)]
        if x <= 0 or x == best:
            continue
        cnt = 0
        for q in range(j, b):  # an id's earlier samples were counted when it was first met
            cnt += instance[_pixel(members[q], period)] == x
        if cnt > best_n or (cnt == best_n and x < best):
            best, best_n = x, cnt
    return best


@njit(cache=True, nogil=True)
def _ahead(j, i, hi, nvox, steps=1):  # pragma: no cover - compiled
    """The voxel ``steps`` after block j's i-th among the blocks up to hi (j = hi: none)."""
    for _ in range(steps):
        i += 1
        while j < hi and i >= nvox[j]:
            j += 1
            i = 0
    return j, i


@njit(cache=True, nogil=True)
def _group_run(rows, order, bstart, buffer_of, lo, hi, r3, vrows, nvox):  # pragma: no cover - compiled
    """``_group_blocks`` for the run of blocks lo..hi-1 alone: returns (members, vbeg, off), vbeg and members
    local to the run (its samples start at off = bstart[lo]); vrows and nvox filled at the blocks' places."""
    off = bstart[lo]
    members = np.empty(bstart[hi] - off, dtype=np.int32)
    vbeg = np.empty(bstart[hi] - off + 1, dtype=np.int64)
    _group_blocks(rows, order[off:], bstart[lo:hi + 1] - off, buffer_of[lo:hi], 0, hi - lo, r3,
                  vrows[off:], vbeg, members, nvox[lo:hi])
    return members, vbeg, off


@njit(cache=True, nogil=True)
def update_label_blocks(beta, rows, order, bstart, buffer_of, lo, hi, labels, instance, r3, initial, weight, cap,
                        floor, vrows, vinst, nvox):  # pragma: no cover - compiled
    """Eq. (4) with the cap for the voxels of blocks lo..hi-1 (``frame_blocks``' numbering) from label samples:
    sample s has grid row ``rows[s]`` and label ``labels[s % len(labels)]`` (< k); each voxel gets the share
    of each label among its samples as evidence. Block j's voxels go to vrows[bstart[j]:][:nvox[j]] and, where
    ``instance`` (per pixel like ``labels``) has rows, the instance most of their samples carry (0: none) to
    vinst at the same places. Blocks are disjoint, so runs over disjoint ranges may go in parallel."""
    k = beta.shape[1]
    period = labels.shape[0]
    members, vbeg, off = _group_run(rows, order, bstart, buffer_of, lo, hi, r3, vrows, nvox)
    acc = np.empty(k, dtype=np.float32)
    with_inst = instance.shape[0] > 0
    ja, ia = _ahead(lo, -1, hi, nvox, PREFETCH_AHEAD + 1)  # the voxel whose row is fetched next
    for j in range(lo, hi):
        a = bstart[j]
        for i in range(nvox[j]):
            if ja < hi:
                _fetch_row(beta, vrows[bstart[ja] + ia])
                ja, ia = _ahead(ja, ia, hi, nvox)
            s0, s1 = vbeg[a - off + i], vbeg[a - off + i + 1]
            for c in range(k):
                acc[c] = 0
            share = weight / np.float32(s1 - s0)  # each sample's part of the frame's weight
            for t in range(s0, s1):
                acc[labels[_pixel(members[t], period)]] += share
            _update_row(beta, vrows[a + i], acc, initial, cap, floor)
            if with_inst:
                vinst[a + i] = _majority(members, s0, s1, instance, period)


@njit(cache=True, nogil=True)
def pixel_scales(probs, pixel_of):  # pragma: no cover - compiled
    """Per sampled pixel (rows ``pixel_of`` of ``probs`` (pixels, k)): the divisor that normalises its row (1
    where it sums to 1 within 1e-6, as a softmax does), whether it gives evidence (sum > 0), and how many do."""
    k = probs.shape[1]
    n = pixel_of.shape[0]
    scale = np.empty(n, dtype=np.float32)
    keep = np.empty(n, dtype=np.bool_)
    used = 0
    for p in range(n):
        t = np.float32(0.0)
        for c in range(k):
            t += probs[pixel_of[p], c]
        keep[p] = t > 0
        scale[p] = np.float32(1.0) if abs(t - 1) <= 1e-6 else t
        used += keep[p]
    return scale, keep, used


@njit(cache=True, nogil=True)
def update_prob_blocks(beta, rows, order, bstart, buffer_of, lo, hi, probs, pixel_of, scale, instance, r3,
                       initial, weight, cap, floor, vrows, vinst, nvox):  # pragma: no cover - compiled
    """``update_label_blocks`` for probability samples: sample s reads row ``pixel_of[s % len(pixel_of)]`` of
    ``probs`` (pixels, k) divided by ``scale`` at its pixel (``pixel_scales``); each voxel gets the mean of its
    samples' rows. A block's samples are summed per voxel in sample order, so the image is read in pixel
    order (grouped by voxel, each sample's row was a cache miss: 304k samples, 25 ms of a room frame)."""
    k = beta.shape[1]
    period = pixel_of.shape[0]
    members, vbeg, off = _group_run(rows, order, bstart, buffer_of, lo, hi, r3, vrows, nvox)
    mask = r3 - 1 if r3 & (r3 - 1) == 0 else -1
    big = 0
    for j in range(lo, hi):
        big = max(big, nvox[j])
    block_acc = np.empty((big, k), dtype=np.float32)
    index = np.empty(r3, dtype=np.int32)  # voxel of the block -> its place among the block's voxels
    acc = np.empty(k, dtype=np.float32)
    with_inst = instance.shape[0] > 0
    ja, ia = _ahead(lo, -1, hi, nvox, PREFETCH_AHEAD + 1)  # the voxel whose row is fetched next
    for j in range(lo, hi):
        a, b = bstart[j], bstart[j + 1]
        nv = nvox[j]
        base = buffer_of[j] * r3
        for i in range(nv):
            index[vrows[a + i] - base] = i
            for c in range(k):
                block_acc[i, c] = 0
        for t in range(a, b):
            if t + PREFETCH_AHEAD < b:
                _prefetch(probs, pixel_of[_pixel(order[t + PREFETCH_AHEAD], period)], 0)
            s = order[t]
            p = _pixel(s, period)
            i = index[_local(rows[s], r3, mask)]
            src, d = pixel_of[p], scale[p]
            if d == 1:
                for c in range(k):
                    block_acc[i, c] += probs[src, c]
            else:
                for c in range(k):
                    block_acc[i, c] += probs[src, c] / d
        for i in range(nv):
            if ja < hi:
                _fetch_row(beta, vrows[bstart[ja] + ia])
                ja, ia = _ahead(ja, ia, hi, nvox)
            s0, s1 = vbeg[a - off + i], vbeg[a - off + i + 1]
            share = weight / np.float32(s1 - s0)
            for c in range(k):
                acc[c] = block_acc[i, c] * share
            _update_row(beta, vrows[a + i], acc, initial, cap, floor)
            if with_inst:
                vinst[a + i] = _majority(members, s0, s1, instance, period)


@njit(cache=True, nogil=True)
def gather_voxels(vrows, vinst, bstart, nvox):  # pragma: no cover - compiled
    """The updated voxels' grid rows (in memory order) and instance ids (empty if ``vinst`` is), packed from
    each block's place (``update_label_blocks``)."""
    u = 0
    for j in range(nvox.shape[0]):
        u += nvox[j]
    rows = np.empty(u, dtype=np.int64)
    inst = np.zeros(u if vinst.shape[0] else 0, dtype=np.int64)
    at = 0
    for j in range(nvox.shape[0]):
        for i in range(nvox[j]):
            rows[at] = vrows[bstart[j] + i]
            if vinst.shape[0]:
                inst[at] = vinst[bstart[j] + i]
            at += 1
    return rows, inst


@njit(cache=True, nogil=True)
def _root(parent, s):  # pragma: no cover - compiled
    """The root of segment ``s`` in the union-find ``parent`` table (``Segments.resolve`` for one id)."""
    while parent[s] != s:
        s = parent[s]
    return s


@njit(cache=True, nogil=True)
def _touch_posterior(out, log_l, beta, row, has, total, initial, init_total, s, looks, surf_keys, surf_log,
                     surf_prior, drag_point, drag_radius, drag_log, x, y, z):  # pragma: no cover - compiled
    """``point_beliefs``' touch step for one corner: writes its posterior into ``out`` (k,) and returns True
    where touch evidence reaches it, else False (``out`` then holds its vision belief, unused). The vision
    belief is beta / total (float32, ``initial`` where the corner has no evidence), replaced by its surface's
    ``surf_prior`` where its surface is touched; its surface key and each drag's ball as the docstring of
    ``point_beliefs`` says; the posterior as ``inference.touch.segment_posterior``."""
    k = log_l.shape[0]
    look, top = 0, -1.0
    for j in range(k):
        p = (beta[row, j] / total) if has else (initial[j] / init_total)
        out[j] = p
        if p > top:
            look, top = j, p
    log_l[:] = 0.0
    hit = False
    if s > 0 and surf_keys.shape[0] > 0:
        key = s * looks + look
        at = np.searchsorted(surf_keys, key)
        if at < surf_keys.shape[0] and surf_keys[at] == key:
            log_l += surf_log[at]
            out[:] = surf_prior[at]
            hit = True
    for d in range(drag_point.shape[0]):
        r = drag_radius[d]
        dx = x - drag_point[d, 0]
        if abs(dx) <= r:
            dy, dz = y - drag_point[d, 1], z - drag_point[d, 2]
            if dx * dx + dy * dy + dz * dz <= r * r:
                log_l += drag_log[d]
                hit = True
    if not hit:
        return False
    most = -np.inf
    for j in range(k):
        out[j] = np.log(max(out[j], 1e-300)) + log_l[j]
        most = max(most, out[j])
    total_q = 0.0
    for j in range(k):
        out[j] = np.exp(out[j] - most)
        total_q += out[j]
    for j in range(k):
        out[j] /= total_q
    return True


@njit(cache=True, nogil=True)
def point_beliefs(points, voxel_size, res, table, lo, dims, beta, segment, parent, initial, evidence_floor,
                  looks, surf_keys, surf_log, surf_prior, drag_point, drag_radius,
                  drag_log):  # pragma: no cover - compiled
    """The point query's class beliefs (``fusion.query._corner_beliefs``) in one pass over points (n, 3)
    float64: each point's 8 corner voxels, their trilinear weights and their grid rows
    (through ``table``, the buffer index of every block of the box ``lo`` + [0, dims) of block coordinates,
    -1 where none is allocated; a block outside the box is not allocated), then their ``beta`` (rows, k) and
    ``segment`` (rows, 2), read in place. Returns (class probabilities (n, k) float64, observed (n,), the
    root segment (resolved through ``parent``) of the nearest corner that has one (n,), 0 if none).

    Corners and weights as ``fusion.query.cells``: g = p / voxel_size, base = floor(g), corner c = base +
    offset_c (x fastest), t_c = prod over axes of (g - base) or 1 - (g - base). Per corner: beta_c
    (``initial`` where it has no evidence), has_c. A point with any evidence weighs its corners by
    max(t_c, evidence_floor) * has_c * sum(beta_c), one without by t_c; the weights are renormalised and
    probs = sum_c w_c beta_c / sum(beta_c), as the numpy reference does (its float32 row sums are BLAS's or
    numpy's pairwise ones, these sequential: results agree to float32 rounding).

    Touch evidence (``fusion.segments.Segments.evidence``) turns a corner's vision belief p_c into its
    posterior p_c exp(log L) / Z where it reaches: the summed log evidence ``surf_log`` of its surface (sorted
    keys ``surf_keys``: root segment x ``looks`` + the class p_c ranks first), whose vision belief
    ``surf_prior`` then stands for p_c, and ``drag_log`` of each drag kept to its contact, whose ball
    (``drag_point``, ``drag_radius``) holds the corner's voxel point."""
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
    n_surf, n_drag = surf_keys.shape[0], drag_point.shape[0]
    base = np.empty(3, dtype=np.int64)
    log_l = np.empty(k)
    post = np.empty((8, k))
    touched = np.zeros(8, dtype=np.bool_)
    for i in range(n):
        for ax in range(3):
            g = points[i, ax] / voxel_size
            v = np.int64(np.floor(g))
            base[ax] = v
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
            touched[c] = False
            if n_surf + n_drag > 0:
                touched[c] = _touch_posterior(post[c], log_l, beta, row, has[c], total[c], initial, init_total,
                                              s, looks, surf_keys, surf_log, surf_prior, drag_point,
                                              drag_radius, drag_log,
                                              (base[0] + (c & 1)) * voxel_size,
                                              (base[1] + ((c >> 1) & 1)) * voxel_size,
                                              (base[2] + ((c >> 2) & 1)) * voxel_size)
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
            f = w / total[c]  # one division a corner, not one a class (they were a third of the query's time)
            row = rows[c]
            if touched[c]:
                for j in range(k):
                    probs[i, j] += w * post[c, j]
            elif has[c]:
                for j in range(k):
                    probs[i, j] += f * beta[row, j]
            else:
                for j in range(k):
                    probs[i, j] += f * initial[j]
    return probs, observed, nearest


@njit(cache=True, nogil=True)
def belief_summaries(probs, a, var):  # pragma: no cover - compiled
    """What the point query reports of each row of class probabilities (n, k) float64, in one pass: the
    rows as float32, the most likely class (the first largest of the float32 values, as numpy's ``argmax``)
    and its probability, the entropy -sum p log p of the float32 values (0 log 0 = 0,
    ``inference.dirichlet.entropy``), and the mean and standard deviation of the friction mixture whose class
    components have means ``a`` (k,) and variances ``var`` (k,): m = sum_i p_i a_i, v = sum_i p_i var_i +
    sum_i p_i (a_i - m)^2 (``inference.normal_gamma.friction_mean`` / ``friction_variance``; infinite where a
    class of p_i > 0 has infinite variance). Results agree with those numpy expressions to float32
    rounding."""
    n, k = probs.shape
    p32 = np.empty((n, k), dtype=np.float32)
    label = np.empty(n, dtype=np.int64)
    conf = np.empty(n, dtype=np.float32)
    ent = np.empty(n, dtype=np.float32)
    mean = np.empty(n, dtype=np.float32)
    std = np.empty(n, dtype=np.float32)
    for i in range(n):
        best, top, h, m = 0, np.float32(-1.0), np.float32(0.0), 0.0
        for j in range(k):
            q = np.float32(probs[i, j])
            p32[i, j] = q
            if q > top:
                best, top = j, q
            if q > 0:
                h -= q * np.log(q)
            m += probs[i, j] * a[j]
        v = 0.0
        for j in range(k):
            if probs[i, j] > 0:
                d = a[j] - m
                v += probs[i, j] * (var[j] + d * d)
        label[i], conf[i], ent[i], mean[i], std[i] = best, top, h, m, np.sqrt(v)
    return p32, label, conf, ent, mean, std


@njit(cache=True, nogil=True)
def voxel_tallies(beta, segment, weight, parent, blocks, keys, res, initial, voxel_size, looks, surf_keys,
                  surf_log, surf_prior, drag_point, drag_radius, drag_log):  # pragma: no cover - compiled
    """One pass over the voxels of the blocks ``blocks`` (buffer indices; block coordinates ``keys``) for the
    map's summary: (voxels with class evidence per most likely class (k,) (``fusion.outputs.voxel_counts``);
    per root segment s (resolved through ``parent``), over its observed voxels (weight > 0): voxel count
    (S,), votes (S, k) for each voxel's most likely class, summed class probabilities (S, k) float64, eq. (5)
    with ``initial`` for a voxel without evidence and the touch evidence applied as ``point_beliefs`` applies
    it to a corner (``fusion.segments.segment_summary``)). Ties go to the lowest class, as numpy's argmax."""
    k = beta.shape[1]
    r3 = res * res * res
    n_seg = parent.shape[0]
    by_class = np.zeros(k, dtype=np.int64)
    counts = np.zeros(n_seg, dtype=np.int64)
    votes = np.zeros((n_seg, k), dtype=np.int64)
    mass = np.zeros((n_seg, k))
    touch = surf_keys.shape[0] + drag_point.shape[0] > 0
    post = np.empty(k)
    log_l = np.empty(k)
    init_total = 0.0
    for c in range(k):
        init_total += initial[c]
    for bi in range(blocks.shape[0]):
        b = blocks[bi]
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
            touched = False
            if touch:
                local = row - b * r3
                touched = _touch_posterior(post, log_l, beta, row, has, total, initial, init_total, s, looks,
                                           surf_keys, surf_log, surf_prior, drag_point, drag_radius, drag_log,
                                           (keys[bi, 0] * res + local % res) * voxel_size,
                                           (keys[bi, 1] * res + local // res % res) * voxel_size,
                                           (keys[bi, 2] * res + local // (res * res)) * voxel_size)
            top, best = 0, -1.0
            for c in range(k):
                if touched:
                    p = post[c]
                else:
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
def surface_voxels(segment, weight, tsdf, beta, parent, blocks, keys, res, reach, initial):  # pragma: no cover
    """``fusion.planes._surface_voxels`` in two passes over the voxels of the blocks ``blocks`` (buffer indices;
    block coordinates ``keys``): the observed voxels (weight > 0) with a segment whose stored TSDF is within
    ``reach`` of 0: (grid rows, integer voxels (n, 3), root segments (through ``parent``), stored TSDF,
    most likely class (of ``initial`` where the voxel has no class evidence; ties to the lowest))."""
    k = beta.shape[1]
    r3 = res * res * res
    n = 0
    for bi in range(blocks.shape[0]):
        for row in range(blocks[bi] * r3, (blocks[bi] + 1) * r3):
            if segment[row, 0] > 0 and weight[row, 0] > 0 and abs(tsdf[row, 0]) <= reach:
                n += 1
    rows = np.empty(n, dtype=np.int64)
    vox = np.empty((n, 3), dtype=np.int64)
    seg = np.empty(n, dtype=np.int64)
    sdf = np.empty(n, dtype=np.float32)
    look = np.empty(n, dtype=np.int64)
    prior = 0
    for c in range(k):
        if initial[c] > initial[prior]:
            prior = c
    i = 0
    for bi in range(blocks.shape[0]):
        b = blocks[bi]
        for row in range(b * r3, (b + 1) * r3):
            if not (segment[row, 0] > 0 and weight[row, 0] > 0 and abs(tsdf[row, 0]) <= reach):
                continue
            local = row - b * r3
            rows[i] = row
            vox[i, 0] = keys[bi, 0] * res + local % res
            vox[i, 1] = keys[bi, 1] * res + local // res % res
            vox[i, 2] = keys[bi, 2] * res + local // (res * res)
            seg[i] = _root(parent, np.int64(segment[row, 0]))
            sdf[i] = tsdf[row, 0]
            top = prior
            if beta[row, 0] > 0:
                top = 0
                for c in range(1, k):
                    if beta[row, c] > beta[row, top]:
                        top = c
            look[i] = top
            i += 1
    return rows, vox, seg, sdf, look


@njit(cache=True, nogil=True)
def connected_parts(n, a, b):  # pragma: no cover - compiled
    """(n,) the connected part of each of n nodes joined by the edges (a[e], b[e]), numbered 0, 1, ... in the
    order of each part's first node (for ``fusion.planes``): a union-find with path halving."""
    parent = np.arange(n)
    for e in range(a.shape[0]):
        x, y = a[e], b[e]
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        while parent[y] != y:
            parent[y] = parent[parent[y]]
            y = parent[y]
        if x != y:
            parent[max(x, y)] = min(x, y)
    out = np.empty(n, dtype=np.int64)
    parts = 0
    for i in range(n):  # a root is the smallest node of its part, so it comes before the rest of the part
        r = i
        while parent[r] != r:
            r = parent[r]
        if r == i:
            out[i] = parts
            parts += 1
        else:
            out[i] = out[r]
    return out


@njit(cache=True, nogil=True)
def mixed_blocks(rows, label, r3, coords, table, low, dims):  # pragma: no cover - compiled
    """(blocks,) for ``fusion.seams.VoxelIndex``: whether a voxel of each grid block (buffer index) can have a
    26-neighbour of another ``label`` among the voxels (their grid ``rows``): the block holds two labels, or a
    block beside it (``coords`` of each buffer index, found through ``table`` as ``voxel_neighbours`` does)
    holds another. The seams of voxels in other blocks are empty, so they need no look-up."""
    n = coords.shape[0]
    lo = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)
    hi = np.full(n, np.iinfo(np.int64).min, dtype=np.int64)
    for v in range(rows.shape[0]):
        b = rows[v] // r3
        lo[b] = min(lo[b], label[v])
        hi[b] = max(hi[b], label[v])
    out = np.zeros(n, dtype=np.bool_)
    for b in range(n):
        if lo[b] > hi[b]:  # no voxel in it
            continue
        if lo[b] != hi[b]:
            out[b] = True
            continue
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                for dz in range(-1, 2):
                    bx, by, bz = coords[b, 0] + dx - low[0], coords[b, 1] + dy - low[1], coords[b, 2] + dz - low[2]
                    if bx < 0 or by < 0 or bz < 0 or bx >= dims[0] or by >= dims[1] or bz >= dims[2]:
                        continue
                    c = table[(bx * dims[1] + by) * dims[2] + bz]
                    if c >= 0 and c < n and lo[c] <= hi[c] and (lo[c] != lo[b] or hi[c] != lo[b]):
                        out[b] = True
    return out


@njit(cache=True, nogil=True, inline="always")
def _carry(n, res):  # pragma: no cover - compiled
    """(blocks stepped, coordinate within the block) of a voxel's local coordinate ``n`` moved by an offset."""
    if 0 <= n < res:
        return 0, n
    step = n // res  # floors, as Python's does
    return step, n - step * res


@njit(cache=True, nogil=True)
def voxel_neighbours(vox, rows, a, offsets, table, low, dims, res, slot, label, differ):  # pragma: no cover
    """(i, j): the pairs of voxels ``a[i]`` and ``j`` (indices into ``vox`` (n, 3), their grid ``rows``)
    ``offsets`` (m, 3) apart, for ``fusion.seams.VoxelIndex``; only those whose ``label`` differs when
    ``differ``. A neighbour in the voxel's own block is its row plus the offset's; one in another block has its
    row from ``table`` (each block's buffer index, -1 where none, over the box of blocks from ``low`` with
    ``dims``, z fastest: ``SemanticMap.block_table``); its index comes from ``slot`` (each grid row's voxel,
    -1 where none or past its end)."""
    r3 = res * res * res
    i_out = np.empty(max(a.shape[0], 16), dtype=np.int64)
    j_out = np.empty_like(i_out)
    total = 0
    for ii in range(a.shape[0]):
        v = a[ii]
        x0, y0, z0 = vox[v, 0], vox[v, 1], vox[v, 2]
        bx0, by0, bz0 = x0 // res, y0 // res, z0 // res
        lx, ly, lz = x0 - bx0 * res, y0 - by0 * res, z0 - bz0 * res
        for k in range(offsets.shape[0]):
            ox, oy, oz = offsets[k, 0], offsets[k, 1], offsets[k, 2]
            cx, nx = _carry(lx + ox, res)
            cy, ny = _carry(ly + oy, res)
            cz, nz = _carry(lz + oz, res)
            if cx == 0 and cy == 0 and cz == 0:  # in the voxel's own block
                row = rows[v] + ox + res * oy + res * res * oz
            else:
                bx, by, bz = bx0 + cx - low[0], by0 + cy - low[1], bz0 + cz - low[2]
                if bx < 0 or by < 0 or bz < 0 or bx >= dims[0] or by >= dims[1] or bz >= dims[2]:
                    continue
                block = table[(bx * dims[1] + by) * dims[2] + bz]
                if block < 0:
                    continue
                row = block * r3 + nx + res * ny + res * res * nz
            if row >= slot.shape[0]:
                continue
            w = slot[row]
            if w < 0 or (differ and label[w] == label[v]):
                continue
            if total == i_out.shape[0]:  # grow the output
                i_new = np.empty(2 * total, dtype=np.int64)
                j_new = np.empty(2 * total, dtype=np.int64)
                i_new[:total] = i_out
                j_new[:total] = j_out
                i_out, j_out = i_new, j_new
            i_out[total] = ii
            j_out[total] = w
            total += 1
    return i_out[:total].copy(), j_out[:total].copy()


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


OVERLAP_CELLS = 1 << 22
"""``instance_overlaps`` counts in dense tables while they have at most this many cells (else it declines)."""


@njit(cache=True, nogil=True)
def instance_overlaps(instance, segment):  # pragma: no cover - compiled
    """What ``fusion.segments.Segments.associate`` counts of a frame's voxels (instances (n,) > 0, root
    segments (n,) >= 0), as its ``np.unique`` calls give it, by counting in dense tables: (done, instance ids
    (sorted) and their voxel counts, the (instance, segment) pairs of the voxels with a segment sorted by
    instance then segment, their counts, the segments in view (sorted) and their counts). ``done`` is False,
    and the rest empty, where a table would exceed ``OVERLAP_CELLS``."""
    n = instance.shape[0]
    top_i = np.int64(0)
    top_s = np.int64(0)
    for v in range(n):
        top_i = max(top_i, instance[v])
        top_s = max(top_s, segment[v])
    empty = np.zeros(0, dtype=np.int64)
    if n == 0 or top_s + 1 > OVERLAP_CELLS or top_i + 1 > OVERLAP_CELLS:
        return n == 0, empty, empty, empty, empty, empty, empty, empty
    per_instance = np.zeros(top_i + 1, dtype=np.int64)
    per_segment = np.zeros(top_s + 1, dtype=np.int64)
    for v in range(n):
        per_instance[instance[v]] += 1
        if segment[v] > 0:
            per_segment[segment[v]] += 1
    local = np.full(top_s + 1, -1, dtype=np.int64)
    in_view = 0
    for s in range(1, top_s + 1):
        if per_segment[s]:
            local[s] = in_view
            in_view += 1
    if (top_i + 1) * max(in_view, 1) > OVERLAP_CELLS:
        return False, empty, empty, empty, empty, empty, empty, empty
    table = np.zeros((top_i + 1) * max(in_view, 1), dtype=np.int64)
    for v in range(n):
        if segment[v] > 0:
            table[instance[v] * in_view + local[segment[v]]] += 1
    view_seg = np.empty(in_view, dtype=np.int64)
    view_count = np.empty(in_view, dtype=np.int64)
    for s in range(1, top_s + 1):
        if local[s] >= 0:
            view_seg[local[s]] = s
            view_count[local[s]] = per_segment[s]
    ids = np.flatnonzero(per_instance)
    pairs = np.count_nonzero(table)
    pair_inst = np.empty(pairs, dtype=np.int64)
    pair_seg = np.empty(pairs, dtype=np.int64)
    overlap = np.empty(pairs, dtype=np.int64)
    at = 0
    for i in range(top_i + 1):
        for l in range(in_view):
            c = table[i * in_view + l]
            if c:
                pair_inst[at], pair_seg[at], overlap[at] = i, view_seg[l], c
                at += 1
    return True, ids, per_instance[ids], pair_inst, pair_seg, overlap, view_seg, view_count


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


# -- the picture (``fusion.render.cluster``): one vertex per cell ------------------------------------------

@njit(cache=True, nogil=True)
def cluster_cells(vertices, triangles, lo, cell, dims):  # pragma: no cover - compiled
    """``fusion.render.cluster``'s reduction over a dense table of its ``dims`` cells (x slowest): each vertex
    falls in the cell floor((v - lo) / cell), the difference in the dtype of ``vertices`` and ``lo`` and the
    quotient in float64, as numpy computes it; returns (the first vertex of
    each occupied cell, in cell order; the triangles over those cells' ranks whose three corners lie in three
    different cells)."""
    n = vertices.shape[0]
    cells = dims[0] * dims[1] * dims[2]
    first = np.full(cells, n, dtype=np.int64)
    key = np.empty(n, dtype=np.int64)
    for i in range(n):
        a = np.int64(np.floor((vertices[i, 0] - lo[0]) / cell))
        b = np.int64(np.floor((vertices[i, 1] - lo[1]) / cell))
        c = np.int64(np.floor((vertices[i, 2] - lo[2]) / cell))
        k = (a * dims[1] + b) * dims[2] + c
        key[i] = k
        if first[k] == n:
            first[k] = i
    rank = np.empty(cells, dtype=np.int64)
    used = 0
    for k in range(cells):
        if first[k] < n:
            rank[k] = used
            first[used] = first[k]
            used += 1
    out = np.empty((triangles.shape[0], 3), dtype=np.int64)
    m = 0
    for t in range(triangles.shape[0]):
        p = rank[key[triangles[t, 0]]]
        q = rank[key[triangles[t, 1]]]
        r = rank[key[triangles[t, 2]]]
        if p != q and q != r and p != r:
            out[m, 0], out[m, 1], out[m, 2] = p, q, r
            m += 1
    return first[:used].copy(), out[:m].copy()


# -- the surface (``fusion.marching``): marching cubes over the map's blocks --------------------------------

@njit(cache=True, nogil=True, inline="always")
def _voxel_xyz(v, res):  # pragma: no cover - compiled
    """Local voxel ``v`` of a block as (x, y, z), x fastest (Open3D's order)."""
    return v % res, (v // res) % res, v // (res * res)


@njit(cache=True, nogil=True, inline="always")
def _neighbour(nb, j, x, y, z, res):  # pragma: no cover - compiled
    """(the list position of the block holding local voxel (x, y, z) of block ``j``, each coordinate in
    -1..res, one step into the neighbour blocks, -1 where it is not allocated; the voxel's index within that
    block); ``nb`` (m, 27) the list positions of each block's neighbours, (dx + 1) + 3 (dy + 1) + 9 (dz + 1)."""
    dx = np.int64(x >= res) - np.int64(x < 0)
    dy = np.int64(y >= res) - np.int64(y < 0)
    dz = np.int64(z >= res) - np.int64(z < 0)
    return (nb[j, (dx + 1) + 3 * (dy + 1) + 9 * (dz + 1)],
            (x - dx * res) + res * (y - dy * res) + res * res * (z - dz * res))


@njit(cache=True, nogil=True, inline="always")
def _nb_row(nb, buf, j, x, y, z, res):  # pragma: no cover - compiled
    """The grid row of local voxel (x, y, z) of block ``j`` (``_neighbour``), or -1 where its block is not
    allocated."""
    p, local = _neighbour(nb, j, x, y, z, res)
    if p < 0:
        return np.int64(-1)
    return buf[p] * res * res * res + local


@njit(cache=True, nogil=True, inline="always")
def _gradient(tsdf, nb, buf, j, x, y, z, res, n):  # pragma: no cover - compiled
    """Central differences of the TSDF at local voxel (x, y, z) of block ``j`` into ``n``, each axis only where
    both its neighbours' blocks are allocated (``n`` keeps what it held otherwise, as Open3D's does)."""
    for a in range(3):
        p = _nb_row(nb, buf, j, x + (a == 0), y + (a == 1), z + (a == 2), res)
        q = _nb_row(nb, buf, j, x - (a == 0), y - (a == 1), z - (a == 2), res)
        if p >= 0 and q >= 0:
            n[a] = tsdf[p] - tsdf[q]


@njit(cache=True, nogil=True, inline="always")
def _edge_owner(nb, j, x, y, z, edges, e, res):  # pragma: no cover - compiled
    """The index (block position x res^3 + local voxel) of the voxel that owns edge ``e`` of the cube at local
    voxel (x, y, z) of block ``j``: the cube's corner it starts from, in this block or a forward neighbour."""
    p, local = _neighbour(nb, j, x + edges[e, 0], y + edges[e, 1], z + edges[e, 2], res)
    return p * res * res * res + local


@njit(cache=True, nogil=True)
def marching_cubes(tsdf, weight, color, keys, buf, nb, res, threshold, voxel_size, edges, tri_table,
                   edge_mask):  # pragma: no cover - compiled
    """Open3D's ``VoxelBlockGrid.extract_triangle_mesh`` over the blocks ``buf`` (grid buffer indices, keys
    ``keys``, neighbours ``nb`` as ``_nb_row`` takes them), in their order, without the GIL. A voxel's cube
    spans it and its 7 forward neighbours; it counts only where all 8 are allocated with weight above
    ``threshold``, corner c (offset (c & 1, c >> 1 & 1, c >> 2 & 1)) inside where its TSDF < 0. Each edge
    crossed (``edge_mask`` of the cube's code; ``edges`` (12, 4): the edge's owner voxel offset and axis) has
    one vertex, owned by the voxel it starts from: at ratio r = -t_o / (t_e - t_o) along it, at voxel_size
    (x + r) in its axis; its normal the TSDF's central differences at both ends, interpolated and normalised
    (+1e-5); its colour theirs interpolated, / 255. ``tri_table`` (256, 16) lists each code's triangles as
    edges. Returns (vertices, triangles, normals, colours), vertices in block, voxel (x fastest) and axis
    order."""
    m = buf.shape[0]
    r3 = res * res * res
    code = np.zeros(m * r3, dtype=np.uint8)
    owns = np.zeros(m * r3, dtype=np.uint8)  # bit a: the voxel owns a vertex on its edge along axis a
    rows = np.empty(8, dtype=np.int64)
    n_tri = 0
    for j in range(m):
        for v in range(r3):
            x, y, z = _voxel_xyz(v, res)
            inner = x < res - 1 and y < res - 1 and z < res - 1  # all 8 corners in this block
            c = 0
            for k in range(8):
                dx, dy, dz = k & 1, (k >> 1) & 1, (k >> 2) & 1
                if inner:
                    row = buf[j] * r3 + v + dx + res * dy + res * res * dz
                else:
                    row = _nb_row(nb, buf, j, x + dx, y + dy, z + dz, res)
                    if row < 0:
                        break
                rows[k] = row
                if tsdf[row] < 0:
                    c |= 1 << k
            if row < 0 or c == 0 or c == 255:  # no surface here whatever the weights (most cubes)
                continue
            valid = True
            for k in range(8):
                if not np.float32(weight[rows[k], 0]) > threshold:
                    valid = False
                    break
            if not valid:
                continue
            code[j * r3 + v] = c
            for t in range(0, 16, 3):
                if tri_table[c, t] < 0:
                    break
                n_tri += 1
            for e in range(12):
                if edge_mask[c] & (1 << e):
                    owns[_edge_owner(nb, j, x, y, z, edges, e, res)] |= 1 << edges[e, 3]
    first = np.empty(m * r3, dtype=np.int32)
    n_vert = 0
    for i in range(m * r3):
        first[i] = n_vert
        o = owns[i]
        n_vert += (o & 1) + ((o >> 1) & 1) + ((o >> 2) & 1)
    vertices = np.empty((n_vert, 3), dtype=np.float32)
    normals = np.empty((n_vert, 3), dtype=np.float32)
    colors = np.empty((n_vert, 3), dtype=np.float32)
    no = np.zeros(3, dtype=np.float32)
    ne = np.zeros(3, dtype=np.float32)
    for j in range(m):
        for v in range(r3):
            o = owns[j * r3 + v]
            if o == 0:
                continue
            x, y, z = _voxel_xyz(v, res)
            row = buf[j] * r3 + v
            t_o = tsdf[row]
            no[:] = 0
            ne[:] = 0
            _gradient(tsdf, nb, buf, j, x, y, z, res, no)
            at = first[j * r3 + v]
            for a in range(3):
                if not o & (1 << a):
                    continue
                row_e = _nb_row(nb, buf, j, x + (a == 0), y + (a == 1), z + (a == 2), res)
                ratio = (np.float32(0) - t_o) / (tsdf[row_e] - t_o)
                for b in range(3):
                    g = np.int64(keys[j, b]) * res + (x, y, z)[b]
                    vertices[at, b] = np.float32(voxel_size) * (np.float32(g) + (ratio if b == a else np.float32(0)))
                _gradient(tsdf, nb, buf, j, x + (a == 0), y + (a == 1), z + (a == 2), res, ne)
                nx = (np.float32(1) - ratio) * no[0] + ratio * ne[0]
                ny = (np.float32(1) - ratio) * no[1] + ratio * ne[1]
                nz = (np.float32(1) - ratio) * no[2] + ratio * ne[2]
                norm = np.float32(np.sqrt(np.float64(nx * nx + ny * ny + nz * nz)) + 1e-5)
                normals[at, 0], normals[at, 1], normals[at, 2] = nx / norm, ny / norm, nz / norm
                for b in range(3):
                    colors[at, b] = ((np.float32(1) - ratio) * np.float32(color[row, b])
                                     + ratio * np.float32(color[row_e, b])) / np.float32(255)
                at += 1
    triangles = np.empty((n_tri, 3), dtype=np.int32)
    n_tri = 0
    for j in range(m):
        for v in range(r3):
            c = code[j * r3 + v]
            if c == 0:
                continue
            x, y, z = _voxel_xyz(v, res)
            for t in range(0, 16, 3):
                if tri_table[c, t] < 0:
                    break
                for s in range(3):
                    e = tri_table[c, t + s]
                    i = _edge_owner(nb, j, x, y, z, edges, e, res)
                    a = edges[e, 3]
                    o = owns[i]
                    triangles[n_tri, s] = first[i] + ((o & 1) if a > 0 else 0) + (((o >> 1) & 1) if a > 1 else 0)
                n_tri += 1
    return vertices, triangles, normals, colors


# -- depth and colour into the grid (``fusion.integrate.integrate_geometry``) -------------------------------

@njit(cache=True, nogil=True, error_model="numpy")  # no zero test before each division: 9% of its time
def integrate_tsdf(tsdf, weight, color, keys, buf, lo, hi, res, extrinsic, intrinsic, voxel_size, depth,
                   image, depth_scale, depth_max, sdf_trunc, inverse, colour_column,
                   colour_row):  # pragma: no cover - compiled
    """Open3D's ``VoxelBlockGrid.integrate`` (CPU) of one frame over the blocks ``lo:hi`` of ``buf`` (buffer
    indices, block coordinates ``keys``), in float32 as Open3D computes it: voxel (x, y, z) (integers) at
    voxel_size (x, y, z) goes into the camera by ``extrinsic`` (3x4, world to camera) and onto pixel
    (u, v) = (fx x / z + cx, fy y / z + cy) (through 1 / z), truncated to integers where 0 <= u <= W - 1 and
    0 <= v <= H - 1; with d = depth / depth_scale there, a voxel with 0 < d <= depth_max, z > 0 and
    sdf = d - z >= -sdf_trunc takes tsdf <- (w tsdf + min(sdf, sdf_trunc) / sdf_trunc) / (w + 1) and the
    pixel's colour (``image`` uint8 RGB, as float32 x 255, read at the pixel it projects back to) the same
    way, into the stored dtype (uint16: truncated), and w <- w + 1. ``inverse`` holds 1 / (w + 1) for every
    weight and ``colour_column`` / ``colour_row`` the colour pixel of each depth column and row (-1: outside;
    ``colour_pixels``), as Open3D computes them per voxel. Divisions are IEEE's (numba's numpy error model):
    a voxel at z = 0 gets an infinite pixel and is rejected, as it is by Open3D."""
    r3 = res * res * res
    h, w = depth.shape
    e = extrinsic
    fx, fy, cx, cy = intrinsic[0, 0], intrinsic[1, 1], intrinsic[0, 2], intrinsic[1, 2]
    one, multiplier = np.float32(1.0), np.float32(255.0)
    top, right = np.float32(h - 1), np.float32(w - 1)
    zs = np.empty(res, dtype=np.float32)
    us = np.empty(res, dtype=np.float32)
    rs = np.empty(res, dtype=np.float32)
    for j in range(lo, hi):
        base = buf[j] * r3
        for vz in range(res):
            z = np.float32(keys[j, 2] * res + vz) * voxel_size
            for vy in range(res):
                y = np.float32(keys[j, 1] * res + vy) * voxel_size
                for vx in range(res):  # a row's projections apart from its updates: LLVM vectorises them
                    x = np.float32(keys[j, 0] * res + vx) * voxel_size
                    zc = x * e[2, 0] + y * e[2, 1] + z * e[2, 2] + e[2, 3]
                    xc = x * e[0, 0] + y * e[0, 1] + z * e[0, 2] + e[0, 3]
                    yc = x * e[1, 0] + y * e[1, 1] + z * e[1, 2] + e[1, 3]
                    inv_z = one / zc
                    zs[vx] = zc
                    us[vx] = fx * xc * inv_z + cx
                    rs[vx] = fy * yc * inv_z + cy
                for vx in range(res):
                    zc = zs[vx]
                    u = us[vx]
                    r = rs[vx]
                    if not zc > 0:  # Open3D rejects it after the look-up (z <= 0): the same voxels
                        continue
                    if not (r >= 0 and u >= 0 and r <= top and u <= right):
                        continue
                    ui, ri = np.int64(u), np.int64(r)
                    d = depth[ri, ui] / depth_scale
                    sdf = d - zc
                    if d <= 0 or d > depth_max or sdf < -sdf_trunc:
                        continue
                    if not sdf < sdf_trunc:
                        sdf = sdf_trunc
                    sdf /= sdf_trunc
                    row = base + vx + res * (vy + res * vz)
                    inv_wsum = inverse[weight[row, 0]]
                    wt = np.float32(weight[row, 0])
                    tsdf[row] = (wt * tsdf[row] + sdf) * inv_wsum
                    cu, cr = colour_column[ui], colour_row[ri]
                    if cu >= 0 and cr >= 0:
                        for c in range(3):
                            color[row, c] = np.uint16((wt * np.float32(color[row, c])
                                                       + np.float32(image[cr, cu, c]) * multiplier) * inv_wsum)
                    weight[row, 0] = np.uint16(wt + one)

def colour_pixels(intrinsic: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(column (width,), row (height,)) int64: the colour pixel Open3D's integrate reads for a voxel seen at
    depth pixel (u, r): the pixel unprojected at depth 1 and projected back (float32, through 1 / 1), rounded,
    -1 where it falls outside the image (with the depth image's size)."""
    f = intrinsic.astype(np.float32)
    one = np.float32(1.0)
    out = []
    for n, fc, c in ((width, f[0, 0], f[0, 2]), (height, f[1, 1], f[1, 2])):
        p = np.arange(n, dtype=np.float32)
        back = fc * ((p - c) * one / fc) * one + c
        inside = (back >= 0) & (back <= np.float32(n - 1))
        out.append(np.where(inside, np.floor(back + np.float32(0.5)).astype(np.int64), -1))
    return out[0], out[1]
