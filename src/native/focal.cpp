// Focal volume kernels of usdibl._native: exact 3D DDA of radiance samples (rays) through a
// sparse voxel grid, and trilinear / nearest lookups in the sparse result.
//
// References: Amanatides, J., Woo, A. (1987). A fast voxel traversal algorithm for ray
// tracing. Eurographics '87. Unger, J., Kronander, J., Larsson, P., Gustavson, S., Löw, J.,
// Ynnerman, A. (2013). Spatially varying image based lighting using HDR-video. Computers &
// Graphics 37(7).
//
// Traversal model (shared, operation for operation, with the numpy reference
// usdibl.spatial.focal_volume.reference_visits, so the two agree exactly, not approximately):
//   g = (origin - bounds_min) / h, e = direction / h (float64; float32 input is widened first),
//   inv = 1 / e per axis. The crossing parameter of plane k of axis a is
//   t_a(k) = (k - g_a) * inv_a. Voxels are half-open: voxel c of an axis spans [c, c + 1).
//   The ray occupies t in [t0, t1], t0 = max(0, max_a t_a(entry plane)), t1 = min_a
//   t_a(exit plane). Between consecutive distinct crossing parameters the voxel is constant;
//   every such interval of positive length inside (t0, t1) is one visit. Along an axis with
//   e > 0 the voxel is the largest k with t_a(k) <= t, with e < 0 it is (smallest k with
//   t_a(k) <= t) - 1. Consequences (the tie-breaking rules):
//     * a ray through an edge or corner steps every tied axis at once: the voxels it only
//       touches in a point are not counted;
//     * a ray lying in a grid plane x = k belongs to the voxel on the + side (c = k) when it
//       is parallel to that plane (half-open cells), and a ray that starts exactly on a plane
//       and leaves it counts only the voxel it moves into;
//     * an axis whose direction component is 0 or whose reciprocal overflows (|e| < ~1e-308)
//       is parallel: its voxel is floor(g) and must lie in [0, n);
//     * rays go forward only (t >= 0); a ray starting inside the grid starts in its voxel.
//   Rays with a non-finite origin, direction or radiance, or a direction with no usable
//   component, are skipped and counted as invalid.
//
// Sparse layout (why): every thread owns private accumulators and the partials are merged at
// the end (no atomics on the accumulation path; the only atomics count allocated bricks for
// the memory limit and hand out emission slabs). Accumulators live in 8^3-voxel bricks of
// 64-byte cells, allocated on first touch; a cell holds everything one voxel update writes
// (count, RGB sums, the luminance shift and shifted sum of squares, log-luminance sum and sum
// of squares), so an update touches one cache line: the layout that measured 65-76 M
// updates/s with dense per-thread buffers. Bricks are found through a dense per-thread table
// of brick pointers, one entry per 8^3 voxels (16 MiB at 1024^3, calloc'ed so the pages no
// ray touches are never mapped): one load and a null test per visit, where a hash map keyed by
// brick coordinate would cost a probe, and the memory still follows the touched bricks (8
// bytes of table per 32 KiB brick of the bounding box). Bricks come from 8 MiB anonymous mmap
// slabs aligned to 2 MiB and madvise'd for transparent huge pages (zero pages, faulted in on
// first write; with 4 KiB pages, 128 MiB of bricks miss the TLB on nearly every update).
// Each thread runs its traversal 16 cells ahead of its updates and prefetches every cell, so
// the cache misses of incoherent rays overlap (3x on random rays at 128^3). Rays go to threads
// in fixed interleaved chunks of 1024, so a given thread count always adds in the same order.
//
// Statistics per voxel (why luminance and not per-channel variance): the count and the
// float64 RGB sums give the mean radiance; the variance is that of Rec.709 luminance
// Y = 0.2126 R + 0.7152 G + 0.0722 B, kept as the shifted sum of squares sum (Y - K)^2 with K
// the voxel's first sample (robust against cancellation, no division per update); log
// luminance log(max(Y, floor)) keeps a plain sum and sum of squares (values are O(10), so
// float64 cancellation stays near 1e-13). Per-channel RGB second moments would need three
// more doubles: 9 values plus the count do not fit one cache line. Thread partials merge
// with Chan's pairwise update.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/array.h>
#include <nanobind/stl/string.h>

#include <sys/mman.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace nb = nanobind;
using namespace nb::literals;

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kWr = 0.2126, kWg = 0.7152, kWb = 0.0722;  // Rec.709 luminance
constexpr int64_t kBrickEdge = 8;
constexpr int64_t kBrickVoxels = 512;
constexpr size_t kSlabBytes = size_t(8) << 20;  // 8 MiB: 256 bricks, 2 MiB aligned (THP)
constexpr size_t kHugeBytes = size_t(2) << 20;
constexpr int64_t kChunkRays = 1024;            // rays per work chunk (interleaved by thread)
constexpr int64_t kMaxBricks = int64_t(1) << 24;  // brick table limit: 2048^3 voxels
// Bytes per output voxel: native arrays (ijk 12, count 8, sum_rgb 24, lum_m2 8, log 16) and
// the float32 views Python derives from them (mean 12, three variances / means 12, key 8).
constexpr size_t kOutputBytesPerVoxel = 68 + 32;

struct alignas(64) Cell {
    uint64_t count;
    double sum[3];      // sum of R, G, B
    double shift;       // K: luminance of this thread's first sample in the voxel
    double m2;          // sum of (Y - K)^2
    double log_sum;     // sum of log(max(Y, floor))
    double log_sumsq;   // sum of log(max(Y, floor))^2
};
static_assert(sizeof(Cell) == 64, "one voxel = one cache line");
constexpr size_t kBrickBytes = sizeof(Cell) * kBrickVoxels;  // 32 KiB
static_assert(kSlabBytes % kBrickBytes == 0, "slabs hold whole bricks");

struct FreeDeleter {
    void operator()(void* p) const noexcept { std::free(p); }
};

class FocalMemoryError : public std::runtime_error {
   public:
    using std::runtime_error::runtime_error;
};

struct Grid {
    double bmin[3];
    double h;
    int64_t n[3];
    int64_t nb[3];
    int64_t total_bricks;
};

Grid make_grid(const std::array<double, 3>& bmin, double h, const std::array<int64_t, 3>& dims) {
    Grid g{};
    // (bounded so that (origin - bounds_min) / h and direction / h stay far from overflow)
    if (!(h >= 1e-15 && h <= 1e15)) throw std::invalid_argument("voxel_size must be in [1e-15, 1e15]");
    int64_t tb = 1;
    for (int a = 0; a < 3; ++a) {
        if (!std::isfinite(bmin[a])) throw std::invalid_argument("bounds_min must be finite");
        if (dims[a] < 1 || dims[a] > (int64_t(1) << 20))
            throw std::invalid_argument("dims must be in [1, 2^20] per axis, got " + std::to_string(dims[a]));
        g.bmin[a] = bmin[a];
        g.n[a] = dims[a];
        g.nb[a] = (dims[a] + kBrickEdge - 1) / kBrickEdge;
        tb *= g.nb[a];
        if (tb > kMaxBricks)
            throw std::invalid_argument(
                "grid too large: more than 2^24 bricks of 8^3 voxels (2048^3 voxels); use a larger voxel size");
    }
    g.h = h;
    g.total_bricks = tb;
    return g;
}

// ---------------------------------------------------------------------------------------------
// Exact traversal. Returns 0 miss, 1 hit, 2 degenerate (no usable direction component).
// visit(cx, cy, cz) is called once per positive-length interval, in order along the ray.
//
// xclip (optional) = {i0, i1}: visit only the part of the ray inside the slab i0 <= x < i1.
// The traversal's state at time t is a pure function of t (per axis, the index whose lower
// plane, by the same t_of expression, was crossed last; tied planes cross together), so
// starting at the slab's entry time and stopping at its exit visits exactly the voxels, in
// the same order, that a whole-grid traversal visits inside the slab.
template <class Visit>
inline int traverse(const double g[3], const double e[3], const double hi[3], Visit&& visit,
                    const int64_t* xclip = nullptr) {
    double inv[3];
    bool par[3];
    double t0 = 0.0, t1 = kInf;
    int moving = 0;
    for (int a = 0; a < 3; ++a) {
        par[a] = true;
        inv[a] = 0.0;
        if (e[a] != 0.0) {
            const double r = 1.0 / e[a];
            if (std::isfinite(r)) {
                par[a] = false;
                inv[a] = r;
                ++moving;
            }
        }
    }
    if (moving == 0) return 2;
    for (int a = 0; a < 3; ++a) {
        if (par[a]) {
            if (!(g[a] >= 0.0 && g[a] < hi[a])) return 0;
        } else {
            const double lo_plane = e[a] > 0.0 ? 0.0 : hi[a];
            const double hi_plane = e[a] > 0.0 ? hi[a] : 0.0;
            t0 = std::max(t0, (lo_plane - g[a]) * inv[a]);
            t1 = std::min(t1, (hi_plane - g[a]) * inv[a]);
        }
    }
    if (!(t0 < t1)) return 0;
    if (xclip) {
        const double lo = static_cast<double>(xclip[0]), hi_x = static_cast<double>(xclip[1]);
        if (par[0]) {
            const double fx = std::floor(g[0]);
            if (!(fx >= lo && fx < hi_x)) return 1;  // crosses the grid, not the slab
        } else {
            const double ta = (lo - g[0]) * inv[0], tb = (hi_x - g[0]) * inv[0];  // = t_of(i0), t_of(i1)
            t0 = std::max(t0, e[0] > 0.0 ? ta : tb);
            t1 = std::min(t1, e[0] > 0.0 ? tb : ta);
            if (!(t0 < t1)) return 1;
        }
    }

    int64_t c[3], step[3], plane_off[3];
    double tn[3];
    for (int a = 0; a < 3; ++a) {
        const int64_t cmax = static_cast<int64_t>(std::ceil(hi[a]));
        if (par[a]) {
            c[a] = static_cast<int64_t>(std::floor(g[a]));
            step[a] = 0;
            plane_off[a] = 0;
            tn[a] = kInf;
            continue;
        }
        const double p = g[a] + t0 * e[a];
        auto t_of = [&](int64_t k) { return (static_cast<double>(k) - g[a]) * inv[a]; };
        if (e[a] > 0.0) {
            // largest k with t(k) <= t0
            double fk = std::floor(p);
            fk = std::min(std::max(fk, -1.0), static_cast<double>(cmax));
            int64_t k = static_cast<int64_t>(fk);
            while (k < cmax && t_of(k + 1) <= t0) ++k;
            while (k > -1 && t_of(k) > t0) --k;
            c[a] = k;
            step[a] = 1;
            plane_off[a] = 1;
        } else {
            // (smallest m with t(m) <= t0) - 1
            double fm = std::ceil(p);
            fm = std::min(std::max(fm, 0.0), static_cast<double>(cmax + 1));
            int64_t m = static_cast<int64_t>(fm);
            while (m > 0 && t_of(m - 1) <= t0) --m;
            while (m < cmax + 1 && t_of(m) > t0) ++m;
            c[a] = m - 1;
            step[a] = -1;
            plane_off[a] = 0;
        }
        tn[a] = t_of(c[a] + plane_off[a]);
    }
    double t = t0;
    for (;;) {
        const double tm = std::min(std::min(tn[0], tn[1]), std::min(tn[2], t1));
        if (tm > t) visit(c[0], c[1], c[2]);
        if (tm >= t1) break;
        t = tm;
        // every tied axis steps (edges and corners); branch-free: which axis steps next is
        // data-dependent and would mispredict on nearly every step
        for (int a = 0; a < 3; ++a) {
            const bool s = tn[a] == tm;
            c[a] += s ? step[a] : 0;
            const double nt = (static_cast<double>(c[a] + plane_off[a]) - g[a]) * inv[a];
            tn[a] = s ? nt : tn[a];
        }
    }
    return 1;
}

// ---------------------------------------------------------------------------------------------
// Input views.
struct RayInput {
    const void* o = nullptr;
    const void* d = nullptr;
    const float* rad = nullptr;  // may be null (memory estimate only)
    bool f64 = true;
    int64_t n = 0;

    template <class T>
    static inline void load3(const void* p, int64_t i, double out[3]) {
        const T* q = static_cast<const T*>(p) + 3 * i;
        out[0] = static_cast<double>(q[0]);
        out[1] = static_cast<double>(q[1]);
        out[2] = static_cast<double>(q[2]);
    }
    inline void origin(int64_t i, double out[3]) const {
        if (f64) load3<double>(o, i, out); else load3<float>(o, i, out);
    }
    inline void dir(int64_t i, double out[3]) const {
        if (f64) load3<double>(d, i, out); else load3<float>(d, i, out);
    }
};

using AnyRays = nb::ndarray<nb::c_contig, nb::device::cpu>;
using Radiance = nb::ndarray<const float, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;

RayInput make_input(const AnyRays& origins, const AnyRays& dirs) {
    RayInput in;
    if (origins.ndim() != 2 || origins.shape(1) != 3 || dirs.ndim() != 2 || dirs.shape(1) != 3)
        throw std::invalid_argument("origins and dirs must be (N, 3) arrays");
    if (origins.shape(0) != dirs.shape(0))
        throw std::invalid_argument("origins and dirs must have the same number of rows");
    const bool o64 = origins.dtype() == nb::dtype<double>(), o32 = origins.dtype() == nb::dtype<float>();
    const bool d64 = dirs.dtype() == nb::dtype<double>(), d32 = dirs.dtype() == nb::dtype<float>();
    if (!((o64 && d64) || (o32 && d32)))
        throw std::invalid_argument("origins and dirs must both be float64 or both float32, C-contiguous");
    in.o = origins.data();
    in.d = dirs.data();
    in.f64 = o64;
    in.n = static_cast<int64_t>(origins.shape(0));
    return in;
}

inline bool finite3(const double v[3]) {
    return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]);
}

// Static, interleaved partition: chunk c of kChunkRays rays goes to thread c % T.
template <class Body>
void for_thread_chunks(int64_t n, int threads, int tid, Body&& body) {
    const int64_t chunks = (n + kChunkRays - 1) / kChunkRays;
    for (int64_t ch = tid; ch < chunks; ch += threads) {
        const int64_t lo = ch * kChunkRays, hi = std::min(n, lo + kChunkRays);
        if (!body(lo, hi)) return;
    }
}

template <class Fn>
void run_threads(int threads, Fn&& fn) {
    std::vector<std::exception_ptr> errors(threads);
    std::vector<std::thread> pool;
    pool.reserve(threads);
    for (int t = 0; t < threads; ++t) {
        pool.emplace_back([&, t]() {
            try {
                fn(t);
            } catch (...) {
                errors[t] = std::current_exception();
            }
        });
    }
    for (auto& th : pool) th.join();
    for (auto& e : errors)
        if (e) std::rethrow_exception(e);
}

// ---------------------------------------------------------------------------------------------
// Per-thread sparse accumulator.
struct Slab {
    void* p;
};

class Accumulator {
   public:
    Accumulator(int64_t total_bricks, std::atomic<size_t>* bytes_used, size_t byte_limit)
        : used_(bytes_used), limit_(byte_limit) {
        table_ = static_cast<Cell**>(std::calloc(static_cast<size_t>(total_bricks), sizeof(Cell*)));
        if (!table_) throw std::bad_alloc();
    }
    ~Accumulator() { release(); }
    Accumulator(const Accumulator&) = delete;
    Accumulator& operator=(const Accumulator&) = delete;

    // Brick b, allocated (zeroed) on first touch; nullptr when the byte limit is reached.
    inline Cell* brick(int64_t b) {
        Cell* p = table_[b];
        if (__builtin_expect(p != nullptr, 1)) return p;
        return allocate(b);
    }
    inline Cell* find(int64_t b) const { return table_[b]; }
    size_t brick_count() const { return bricks_; }
    void release() {
        for (auto& s : slabs_) munmap(s.p, kSlabBytes);
        slabs_.clear();
        bricks_ = 0;
        std::free(table_);
        table_ = nullptr;
    }

   private:
    Cell* allocate(int64_t b) {
        if (limit_ && used_->fetch_add(kBrickBytes, std::memory_order_relaxed) + kBrickBytes > limit_) return nullptr;
        if (slab_left_ == 0) {
            // over-map by 2 MiB and trim, so the slab is 2 MiB aligned and transparent huge
            // pages can back it (128 MiB of bricks in 4 KiB pages would miss the TLB on
            // nearly every voxel update)
            void* raw = mmap(nullptr, kSlabBytes + kHugeBytes, PROT_READ | PROT_WRITE,
                             MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
            if (raw == MAP_FAILED) throw std::bad_alloc();
            const uintptr_t r = reinterpret_cast<uintptr_t>(raw);
            const uintptr_t a = (r + kHugeBytes - 1) & ~(uintptr_t(kHugeBytes) - 1);
            if (a > r) munmap(raw, a - r);
            const uintptr_t end = r + kSlabBytes + kHugeBytes, slab_end = a + kSlabBytes;
            if (end > slab_end) munmap(reinterpret_cast<void*>(slab_end), end - slab_end);
            void* p = reinterpret_cast<void*>(a);
#ifdef MADV_HUGEPAGE
            madvise(p, kSlabBytes, MADV_HUGEPAGE);
#endif
            slabs_.push_back({p});
            slab_next_ = static_cast<char*>(p);
            slab_left_ = kSlabBytes / kBrickBytes;
        }
        Cell* cell = reinterpret_cast<Cell*>(slab_next_);
        slab_next_ += kBrickBytes;
        --slab_left_;
        ++bricks_;
        table_[b] = cell;
        return cell;
    }

    std::atomic<size_t>* used_;
    size_t limit_;
    Cell** table_ = nullptr;  // dense per-thread brick table (calloc: untouched pages stay unmapped)
    size_t bricks_ = 0;
    std::vector<Slab> slabs_;
    char* slab_next_ = nullptr;
    size_t slab_left_ = 0;
};

inline void merge_cell(Cell& a, const Cell& b) {
    if (b.count == 0) return;
    if (a.count == 0) {
        a = b;
        return;
    }
    const double nb_ = static_cast<double>(b.count);
    const double s_b = (kWr * b.sum[0] + kWg * b.sum[1] + kWb * b.sum[2]) - nb_ * b.shift;
    const double delta = b.shift - a.shift;
    a.m2 += b.m2 + 2.0 * delta * s_b + nb_ * delta * delta;
    a.count += b.count;
    a.sum[0] += b.sum[0];
    a.sum[1] += b.sum[1];
    a.sum[2] += b.sum[2];
    a.log_sum += b.log_sum;
    a.log_sumsq += b.log_sumsq;
}

double seconds_since(std::chrono::steady_clock::time_point t) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
}

std::string gib(double bytes) {
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.3g GiB", bytes / double(1u << 30));
    return buf;
}

// ---------------------------------------------------------------------------------------------
// Memory estimate.
struct Estimate {
    bool exact = false;           // brick-resolution pre-pass done
    double bound_bytes = 0;       // cheap upper bound from rays and grid size
    double estimate_bytes = 0;    // exact pre-pass estimate (or the bound when not run)
    int64_t bricks_per_thread_sum = 0;
    int64_t bricks_union = 0;
};

double fixed_bytes(const Grid& g, int threads) {
    // per-thread brick tables and the merged table (pointers), upper bound (lazy pages)
    return double(g.total_bricks) * 8.0 * (threads + 1.0);
}

Estimate estimate_memory(const RayInput& in, const Grid& g, int threads, bool force_exact, size_t limit) {
    Estimate est;
    const int64_t per_ray = g.nb[0] + g.nb[1] + g.nb[2];
    const int64_t rays_per_thread = (in.n + threads - 1) / std::max(1, threads);
    const double bricks_thread = std::min<double>(double(g.total_bricks), double(rays_per_thread) * double(per_ray));
    const double bricks_union = std::min<double>(double(g.total_bricks), double(in.n) * double(per_ray));
    est.bound_bytes = threads * bricks_thread * double(kBrickBytes) + fixed_bytes(g, threads) +
                      bricks_union * double(kBrickVoxels) * double(kOutputBytesPerVoxel);
    est.estimate_bytes = est.bound_bytes;
    est.bricks_per_thread_sum = static_cast<int64_t>(threads * bricks_thread);
    est.bricks_union = static_cast<int64_t>(bricks_union);
    if (!force_exact && (limit == 0 || est.bound_bytes <= double(limit))) return est;

    // Brick-resolution DDA with the same partition: exact touched bricks per thread.
    const size_t words = static_cast<size_t>((g.total_bricks + 63) / 64);
    std::vector<std::vector<uint64_t>> bits(threads);
    const double hi[3] = {double(g.n[0]) / kBrickEdge, double(g.n[1]) / kBrickEdge, double(g.n[2]) / kBrickEdge};
    run_threads(threads, [&](int tid) {
        std::vector<uint64_t>& mine = bits[tid];
        mine.assign(words, 0);
        for_thread_chunks(in.n, threads, tid, [&](int64_t lo, int64_t hi_) {
            for (int64_t i = lo; i < hi_; ++i) {
                double o[3], d[3], gg[3], e[3];
                in.origin(i, o);
                in.dir(i, d);
                if (!finite3(o) || !finite3(d)) continue;
                for (int a = 0; a < 3; ++a) {
                    gg[a] = (o[a] - g.bmin[a]) / g.h / kBrickEdge;
                    e[a] = d[a] / g.h / kBrickEdge;
                }
                traverse(gg, e, hi, [&](int64_t x, int64_t y, int64_t z) {
                    if (uint64_t(x) >= uint64_t(g.nb[0]) || uint64_t(y) >= uint64_t(g.nb[1]) ||
                        uint64_t(z) >= uint64_t(g.nb[2]))
                        return;
                    const int64_t b = (x * g.nb[1] + y) * g.nb[2] + z;
                    mine[size_t(b) >> 6] |= uint64_t(1) << (b & 63);
                });
            }
            return true;
        });
    });
    int64_t sum = 0, uni = 0;
    for (size_t w = 0; w < words; ++w) {
        uint64_t u = 0;
        for (int t = 0; t < threads; ++t) {
            sum += __builtin_popcountll(bits[t][w]);
            u |= bits[t][w];
        }
        uni += __builtin_popcountll(u);
    }
    est.exact = true;
    est.bricks_per_thread_sum = sum;
    est.bricks_union = uni;
    est.estimate_bytes = double(sum) * double(kBrickBytes) + fixed_bytes(g, threads) +
                         double(uni) * double(kBrickVoxels) * double(kOutputBytesPerVoxel);
    return est;
}

int clamp_threads(int threads, int64_t n) {
    if (threads < 1) throw std::invalid_argument("threads must be >= 1");
    const int64_t chunks = std::max<int64_t>(1, (n + kChunkRays - 1) / kChunkRays);
    return static_cast<int>(std::min<int64_t>(std::min(threads, 256), chunks));
}

// ---------------------------------------------------------------------------------------------
template <class T>
nb::ndarray<nb::numpy, T> owned(T* p, std::initializer_list<size_t> shape) {
    nb::capsule own(p, [](void* q) noexcept { delete[] static_cast<T*>(q); });
    return nb::ndarray<nb::numpy, T>(p, shape, own);
}

nb::dict focal_accumulate(const AnyRays& origins, const AnyRays& dirs, const Radiance& radiance,
                          std::array<double, 3> bounds_min, double voxel_size,
                          std::array<int64_t, 3> dims, int threads, double log_floor,
                          uint64_t max_bytes, std::array<int64_t, 2> x_range) {
    const Grid g = make_grid(bounds_min, voxel_size, dims);
    // Only voxels with x_range[0] <= i < x_range[1] accumulate (a slab of the grid for one task
    // of a spatially partitioned build); every ray is still traversed from its entry into the
    // whole grid, so the voxels a ray visits, and their order, do not depend on the slab.
    const int64_t x_lo = std::max<int64_t>(0, x_range[0]);
    const int64_t x_hi = x_range[1] < 0 ? g.n[0] : std::min<int64_t>(g.n[0], x_range[1]);
    if (x_lo >= x_hi) throw std::invalid_argument("x_range must hold at least one voxel column of the grid");
    const int64_t xclip_v[2] = {x_lo, x_hi};
    const int64_t* clip = (x_lo == 0 && x_hi == g.n[0]) ? nullptr : xclip_v;
    RayInput in = make_input(origins, dirs);
    if (static_cast<int64_t>(radiance.shape(0)) != in.n)
        throw std::invalid_argument("radiance must be (N, 3) float32 with one row per ray");
    in.rad = radiance.data();
    if (!(log_floor > 0.0) || !std::isfinite(log_floor)) throw std::invalid_argument("log_floor must be finite and > 0");
    const int T = clamp_threads(threads, in.n);
    const size_t limit = static_cast<size_t>(max_bytes);

    struct ThreadStats {
        int64_t invalid = 0, missed = 0, hit = 0, updates = 0, anomalies = 0;
        bool aborted = false;
    };
    std::vector<ThreadStats> ts(T);
    Estimate est;
    int64_t M = 0;
    std::unique_ptr<int32_t[]> ijk;
    std::unique_ptr<uint64_t[]> cnt;
    std::unique_ptr<double[]> sum, m2, lsum, lsq;
    double t_trace = 0, t_merge = 0, t_emit = 0, t_est = 0;
    size_t bricks_allocated = 0, bricks_union = 0;
    std::string refusal;
    try {
        nb::gil_scoped_release release;
        auto clock = std::chrono::steady_clock::now();
        est = estimate_memory(in, g, T, false, limit);
        t_est = seconds_since(clock);
        if (limit && est.estimate_bytes > double(limit)) {
            refusal = "focal volume needs an estimated " + gib(est.estimate_bytes) + " (" +
                      std::to_string(est.bricks_per_thread_sum) + " bricks of 8^3 voxels x 32 KiB over " +
                      std::to_string(T) + " thread(s), " + std::to_string(est.bricks_union) +
                      " distinct, plus output) for a " + std::to_string(g.n[0]) + "x" + std::to_string(g.n[1]) +
                      "x" + std::to_string(g.n[2]) + " grid and " + std::to_string(in.n) +
                      " rays, over the limit of " + gib(double(limit)) +
                      "; use a larger voxel size, smaller bounds, fewer rays or fewer threads";
        }
        if (refusal.empty()) {
            std::atomic<size_t> used{0};
            std::atomic<bool> abort{false};
            std::vector<std::unique_ptr<Accumulator>> acc(T);
            for (int t = 0; t < T; ++t) acc[t] = std::make_unique<Accumulator>(g.total_bricks, &used, limit);
            const double hi[3] = {double(g.n[0]), double(g.n[1]), double(g.n[2])};
            clock = std::chrono::steady_clock::now();
            run_threads(T, [&](int tid) {
                Accumulator& A = *acc[tid];
                ThreadStats S;  // local: no false sharing between threads
                // Software pipeline: the traversal runs kDepth cells ahead of the updates and
                // prefetches each cell, so cache misses of incoherent rays overlap.
                constexpr int kDepth = 16, kSlots = 32;  // kSlots > kDepth rays can be pending
                struct RayConst { double R, G, B, Y, L, L2; };
                struct Pending { Cell* c; int slot; };
                RayConst rc[kSlots];
                Pending ring[kDepth];
                uint64_t head = 0, tail = 0;
                int slot = 0;
                auto update = [&](const Pending& p) {
                    Cell& c = *p.c;
                    const RayConst& r = rc[p.slot];
                    c.shift = c.count ? c.shift : r.Y;
                    c.count += 1;
                    c.sum[0] += r.R;
                    c.sum[1] += r.G;
                    c.sum[2] += r.B;
                    const double dy = r.Y - c.shift;
                    c.m2 += dy * dy;
                    c.log_sum += r.L;
                    c.log_sumsq += r.L2;
                };
                auto drain = [&]() {
                    while (tail != head) update(ring[tail++ & (kDepth - 1)]);
                };
                for_thread_chunks(in.n, T, tid, [&](int64_t lo, int64_t hi_) {
                    if (abort.load(std::memory_order_relaxed)) return false;
                    for (int64_t i = lo; i < hi_; ++i) {
                        double o[3], d[3];
                        in.origin(i, o);
                        in.dir(i, d);
                        const float* rp = in.rad + 3 * i;
                        const double R = rp[0], G = rp[1], B = rp[2];
                        if (!finite3(o) || !finite3(d) || !std::isfinite(R) || !std::isfinite(G) || !std::isfinite(B)) {
                            ++S.invalid;
                            continue;
                        }
                        const double Y = kWr * R + kWg * G + kWb * B;
                        const double L = std::log(std::max(Y, log_floor));
                        // the slot advances only after a ray that queued updates, so the at most
                        // kDepth pending updates refer to the last kDepth slots in use
                        rc[slot] = RayConst{R, G, B, Y, L, L * L};
                        double gg[3], e[3];
                        for (int a = 0; a < 3; ++a) {
                            gg[a] = (o[a] - g.bmin[a]) / g.h;
                            e[a] = d[a] / g.h;
                        }
                        bool failed = false;
                        int64_t updates = 0;
                        const int r = traverse(gg, e, hi, [&](int64_t x, int64_t y, int64_t z) {
                            if (failed) return;
                            if ((uint64_t(x) >= uint64_t(g.n[0])) | (uint64_t(y) >= uint64_t(g.n[1])) |
                                (uint64_t(z) >= uint64_t(g.n[2]))) {
                                ++S.anomalies;
                                return;
                            }
                            if ((x < x_lo) | (x >= x_hi)) {  // the slab clip of traverse() failed
                                ++S.anomalies;
                                return;
                            }
                            const int64_t b = ((x >> 3) * g.nb[1] + (y >> 3)) * g.nb[2] + (z >> 3);
                            Cell* br = A.brick(b);
                            if (!br) {
                                failed = true;
                                return;
                            }
                            Cell* cell = br + (((x & 7) << 6) | ((y & 7) << 3) | (z & 7));
                            __builtin_prefetch(cell, 1, 3);
                            if (head - tail == kDepth) update(ring[tail++ & (kDepth - 1)]);
                            ring[head++ & (kDepth - 1)] = Pending{cell, slot};
                            ++updates;
                        }, clip);
                        if (failed) {
                            drain();
                            S.aborted = true;
                            abort.store(true, std::memory_order_relaxed);
                            return false;
                        }
                        S.updates += updates;
                        if (updates) slot = (slot + 1) & (kSlots - 1);
                        if (r == 2) ++S.invalid;
                        else if (r == 0) ++S.missed;
                        else ++S.hit;
                    }
                    return true;
                });
                drain();
                ts[tid] = S;
            });
            t_trace = seconds_since(clock);
            for (int t = 0; t < T; ++t) bricks_allocated += acc[t]->brick_count();
            if (abort.load()) {
                refusal = "focal volume ran over the memory limit of " + gib(double(limit)) + " after allocating " +
                          std::to_string(bricks_allocated) + " bricks (" +
                          gib(double(bricks_allocated) * kBrickBytes) + "; the estimate was " +
                          gib(est.estimate_bytes) +
                          "); use a larger voxel size, smaller bounds, fewer rays or fewer threads";
            } else {
                // Reduction: for every brick, the first thread's brick receives the others'.
                clock = std::chrono::steady_clock::now();
                std::unique_ptr<Cell*[], FreeDeleter> merged_owner(
                    static_cast<Cell**>(std::calloc(size_t(g.total_bricks), sizeof(Cell*))));
                Cell** merged = merged_owner.get();
                if (!merged) throw std::bad_alloc();
                run_threads(T, [&](int tid) {
                    const int64_t lo = g.total_bricks * tid / T, hi_ = g.total_bricks * (tid + 1) / T;
                    for (int64_t b = lo; b < hi_; ++b) {
                        Cell* dst = nullptr;
                        for (int t = 0; t < T; ++t) {
                            Cell* src = acc[t]->find(b);
                            if (!src) continue;
                            if (!dst) {
                                dst = src;
                                continue;
                            }
                            for (int64_t v = 0; v < kBrickVoxels; ++v) merge_cell(dst[v], src[v]);
                        }
                        merged[b] = dst;
                    }
                });
                t_merge = seconds_since(clock);
                clock = std::chrono::steady_clock::now();
                // Emission in lexicographic (i, j, k) order, one slab of bricks (equal bi) at a
                // time: its present bricks in (bj, bk) order, then li, bj, lj, bk, lk.
                const int64_t groups = g.nb[0], per_slab = g.nb[1] * g.nb[2];
                std::vector<int64_t> offset(size_t(groups) + 1, 0);
                std::vector<int64_t> nbr(T, 0);
                std::atomic<int64_t> next{0};
                run_threads(T, [&](int tid) {
                    int64_t local_bricks = 0;
                    for (int64_t bi; (bi = next.fetch_add(1)) < groups;) {
                        int64_t n = 0;
                        for (int64_t q = 0; q < per_slab; ++q) {
                            const Cell* br = merged[bi * per_slab + q];
                            if (!br) continue;
                            ++local_bricks;
                            for (int64_t v = 0; v < kBrickVoxels; ++v) n += br[v].count != 0;
                        }
                        offset[size_t(bi) + 1] = n;
                    }
                    nbr[tid] = local_bricks;
                });
                for (int t = 0; t < T; ++t) bricks_union += size_t(nbr[t]);
                for (int64_t gi = 0; gi < groups; ++gi) offset[size_t(gi) + 1] += offset[size_t(gi)];
                M = offset[size_t(groups)];
                ijk.reset(new int32_t[size_t(M) * 3]);
                cnt.reset(new uint64_t[size_t(M)]);
                sum.reset(new double[size_t(M) * 3]);
                m2.reset(new double[size_t(M)]);
                lsum.reset(new double[size_t(M)]);
                lsq.reset(new double[size_t(M)]);
                next = 0;
                run_threads(T, [&](int) {
                    struct Present { int64_t bj, bk; const Cell* p; };
                    std::vector<Present> present;
                    for (int64_t bi; (bi = next.fetch_add(1)) < groups;) {
                        int64_t w = offset[size_t(bi)];
                        if (w == offset[size_t(bi) + 1]) continue;
                        present.clear();
                        for (int64_t q = 0; q < per_slab; ++q)
                            if (const Cell* br = merged[bi * per_slab + q]) present.push_back({q / g.nb[2], q % g.nb[2], br});
                        for (int64_t li = 0; li < 8; ++li) {
                            for (size_t r0 = 0; r0 < present.size();) {
                                size_t r1 = r0;  // run of bricks with the same bj
                                while (r1 < present.size() && present[r1].bj == present[r0].bj) ++r1;
                                const int64_t bj = present[r0].bj;
                                for (int64_t lj = 0; lj < 8; ++lj) {
                                    for (size_t q = r0; q < r1; ++q) {
                                        const Cell* row = present[q].p + (li << 6) + (lj << 3);
                                        const int64_t bk = present[q].bk;
                                        for (int64_t lk = 0; lk < 8; ++lk) {
                                            const Cell& c = row[lk];
                                            if (!c.count) continue;
                                            ijk[3 * w] = int32_t(bi * 8 + li);
                                            ijk[3 * w + 1] = int32_t(bj * 8 + lj);
                                            ijk[3 * w + 2] = int32_t(bk * 8 + lk);
                                            cnt[w] = c.count;
                                            sum[3 * w] = c.sum[0];
                                            sum[3 * w + 1] = c.sum[1];
                                            sum[3 * w + 2] = c.sum[2];
                                            const double n = double(c.count);
                                            const double sy = (kWr * c.sum[0] + kWg * c.sum[1] + kWb * c.sum[2]) - n * c.shift;
                                            m2[w] = std::max(0.0, c.m2 - sy * sy / n);
                                            lsum[w] = c.log_sum;
                                            lsq[w] = c.log_sumsq;
                                            ++w;
                                        }
                                    }
                                }
                                r0 = r1;
                            }
                        }
                    }
                });
                merged_owner.reset();
                t_emit = seconds_since(clock);
            }
            for (auto& a : acc) a->release();
        }
    } catch (const std::bad_alloc&) {
        throw FocalMemoryError("focal volume: out of memory (estimated need " + gib(est.estimate_bytes) + " for a " +
                               std::to_string(g.n[0]) + "x" + std::to_string(g.n[1]) + "x" + std::to_string(g.n[2]) +
                               " grid and " + std::to_string(in.n) +
                               " rays); use a larger voxel size, smaller bounds, fewer rays or fewer threads");
    }
    if (!refusal.empty()) throw FocalMemoryError(refusal);

    ThreadStats tot;
    for (auto& s : ts) {
        tot.invalid += s.invalid;
        tot.missed += s.missed;
        tot.hit += s.hit;
        tot.updates += s.updates;
        tot.anomalies += s.anomalies;
    }
    const size_t m = size_t(M);
    nb::dict out;
    out["ijk"] = owned(ijk.release(), {m, 3});
    out["count"] = owned(cnt.release(), {m});
    out["sum_rgb"] = owned(sum.release(), {m, 3});
    out["lum_m2"] = owned(m2.release(), {m});
    out["log_sum"] = owned(lsum.release(), {m});
    out["log_sumsq"] = owned(lsq.release(), {m});
    nb::dict st;
    st["rays"] = in.n;
    st["rays_traced"] = tot.hit;
    st["rays_invalid"] = tot.invalid;
    st["rays_missed"] = tot.missed;
    st["voxel_updates"] = tot.updates;
    st["voxels"] = M;
    st["threads"] = T;
    st["bricks_allocated"] = int64_t(bricks_allocated);
    st["bricks"] = int64_t(bricks_union);
    st["brick_bytes"] = int64_t(kBrickBytes);
    st["accumulator_bytes"] = double(bricks_allocated) * double(kBrickBytes) + fixed_bytes(g, T);
    st["output_bytes"] = double(M) * 68.0;
    st["estimate_bytes"] = est.estimate_bytes;
    st["estimate_exact"] = est.exact;
    st["anomalies"] = tot.anomalies;
    st["seconds_estimate"] = t_est;
    st["seconds_trace"] = t_trace;
    st["seconds_merge"] = t_merge;
    st["seconds_emit"] = t_emit;
    out["stats"] = st;
    return out;
}

nb::dict focal_memory_estimate(const AnyRays& origins, const AnyRays& dirs, std::array<double, 3> bounds_min,
                               double voxel_size, std::array<int64_t, 3> dims, int threads, bool exact) {
    const Grid g = make_grid(bounds_min, voxel_size, dims);
    const RayInput in = make_input(origins, dirs);
    const int T = clamp_threads(threads, in.n);
    Estimate est;
    {
        nb::gil_scoped_release release;
        est = estimate_memory(in, g, T, exact, 0);
    }
    nb::dict d;
    d["bound_bytes"] = est.bound_bytes;
    d["estimate_bytes"] = est.estimate_bytes;
    d["exact"] = est.exact;
    d["bricks_per_thread_sum"] = est.bricks_per_thread_sum;
    d["bricks_union"] = est.bricks_union;
    d["brick_bytes"] = int64_t(kBrickBytes);
    d["threads"] = T;
    return d;
}

// ---------------------------------------------------------------------------------------------
// Lookups in the sparse result: keys are flat voxel indices (i * ny + j) * nz + k, ascending.
using Keys = nb::ndarray<const int64_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Values = nb::ndarray<const float, nb::c_contig, nb::device::cpu>;
using Points = nb::ndarray<const double, nb::shape<-1, 3>, nb::c_contig, nb::device::cpu>;

nb::ndarray<nb::numpy, float> focal_sample(const Keys& keys, const Values& values, std::array<int64_t, 3> dims,
                                           std::array<double, 3> bounds_min, double voxel_size,
                                           const Points& points, const std::string& method, float fill,
                                           int threads) {
    const size_t M = keys.shape(0);
    size_t C = 1;
    if (values.ndim() == 1) {
        if (values.shape(0) != M) throw std::invalid_argument("values must have one row per key");
    } else if (values.ndim() == 2) {
        if (values.shape(0) != M) throw std::invalid_argument("values must have one row per key");
        C = values.shape(1);
    } else {
        throw std::invalid_argument("values must be (M,) or (M, C) float32");
    }
    if (C < 1 || C > 16) throw std::invalid_argument("values must have 1 to 16 channels");
    int mode;
    if (method == "nearest") mode = 0;
    else if (method == "trilinear") mode = 1;
    else throw std::invalid_argument("method must be 'nearest' or 'trilinear', got '" + method + "'");
    if (!(voxel_size > 0.0)) throw std::invalid_argument("voxel_size must be > 0");
    for (int a = 0; a < 3; ++a)
        if (dims[a] < 1) throw std::invalid_argument("dims must be >= 1");
    if (threads < 1) throw std::invalid_argument("threads must be >= 1");
    const int64_t* K = keys.data();
    const float* V = values.data();
    const size_t N = points.shape(0);
    const double* P = points.data();
    float* out = new float[N * C];
    {
        nb::gil_scoped_release release;
        const int64_t nx = dims[0], ny = dims[1], nz = dims[2];
        auto find = [&](int64_t i, int64_t j, int64_t k) -> int64_t {
            // index of key (i, j, k) or -1
            const int64_t key = (i * ny + j) * nz + k;
            const int64_t* p = std::lower_bound(K, K + M, key);
            return (p != K + M && *p == key) ? int64_t(p - K) : -1;
        };
        const int T = static_cast<int>(std::max<size_t>(1, std::min<size_t>(size_t(threads), (N + 4095) / 4096)));
        run_threads(T, [&](int tid) {
            const size_t lo = N * tid / T, hi = N * (tid + 1) / T;
            double acc[16];
            for (size_t n = lo; n < hi; ++n) {
                float* o = out + n * C;
                double q[3];
                bool ok = true;
                for (int a = 0; a < 3; ++a) {
                    q[a] = (P[3 * n + a] - bounds_min[a]) / voxel_size;
                    ok = ok && std::isfinite(q[a]);
                }
                if (!ok) {
                    for (size_t c = 0; c < C; ++c) o[c] = fill;
                    continue;
                }
                if (mode == 0) {
                    const double fi = std::floor(q[0]), fj = std::floor(q[1]), fk = std::floor(q[2]);
                    int64_t idx = -1;
                    if (fi >= 0 && fi < nx && fj >= 0 && fj < ny && fk >= 0 && fk < nz)
                        idx = find(int64_t(fi), int64_t(fj), int64_t(fk));
                    for (size_t c = 0; c < C; ++c) o[c] = idx >= 0 ? V[size_t(idx) * C + c] : fill;
                    continue;
                }
                // trilinear between voxel centres; absent voxels drop out and the weights of the
                // present ones are renormalised
                double f[3];
                int64_t i0[3];
                for (int a = 0; a < 3; ++a) {
                    const double s = q[a] - 0.5;
                    const double fl = std::floor(s);
                    f[a] = s - fl;
                    i0[a] = fl < -2.0 ? -2 : (fl > 2.0 * (1 << 21) ? int64_t(1) << 22 : int64_t(fl));
                }
                for (size_t c = 0; c < C; ++c) acc[c] = 0.0;
                double wsum = 0.0;
                for (int di = 0; di < 2; ++di) {
                    const int64_t i = i0[0] + di;
                    if (i < 0 || i >= nx) continue;
                    const double wi = di ? f[0] : 1.0 - f[0];
                    for (int dj = 0; dj < 2; ++dj) {
                        const int64_t j = i0[1] + dj;
                        if (j < 0 || j >= ny) continue;
                        const double wj = wi * (dj ? f[1] : 1.0 - f[1]);
                        if (wj == 0.0) continue;
                        const int64_t k0 = i0[2];
                        // one search finds k0 (or the first key after it); k0 + 1 is adjacent
                        const int64_t key = (i * ny + j) * nz + std::max<int64_t>(k0, 0);
                        const int64_t* p = std::lower_bound(K, K + M, key);
                        for (int dk = 0; dk < 2; ++dk) {
                            const int64_t k = k0 + dk;
                            if (k < 0 || k >= nz) continue;
                            const double w = wj * (dk ? f[2] : 1.0 - f[2]);
                            const int64_t want = (i * ny + j) * nz + k;
                            const int64_t* hit = p;
                            while (hit != K + M && *hit < want) ++hit;
                            if (hit == K + M || *hit != want) continue;
                            if (w == 0.0) continue;
                            const float* v = V + size_t(hit - K) * C;
                            for (size_t c = 0; c < C; ++c) acc[c] += w * double(v[c]);
                            wsum += w;
                        }
                    }
                }
                for (size_t c = 0; c < C; ++c) o[c] = wsum > 0.0 ? float(acc[c] / wsum) : fill;
            }
        });
    }
    nb::capsule own(out, [](void* p) noexcept { delete[] static_cast<float*>(p); });
    if (values.ndim() == 1) return nb::ndarray<nb::numpy, float>(out, {N}, own);
    return nb::ndarray<nb::numpy, float>(out, {N, C}, own);
}

}  // namespace

void register_focal(nb::module_& m) {
    nb::exception<FocalMemoryError>(m, "FocalMemoryError", PyExc_MemoryError);
    m.attr("FOCAL_BRICK_BYTES") = int64_t(kBrickBytes);
    m.attr("FOCAL_BRICK_EDGE") = int64_t(kBrickEdge);
    m.def("focal_accumulate", &focal_accumulate, "origins"_a, "dirs"_a, "radiance"_a, "bounds_min"_a,
          "voxel_size"_a, "dims"_a, "threads"_a = 1, "log_floor"_a = 1e-8, "max_bytes"_a = uint64_t(0),
          "x_range"_a = std::array<int64_t, 2>{0, -1},
          "Trace every ray through the grid (exact 3D DDA) and return the touched voxels' sparse "
          "statistics in lexicographic (i, j, k) order. See usdibl/_native.pyi.");
    m.def("focal_memory_estimate", &focal_memory_estimate, "origins"_a, "dirs"_a, "bounds_min"_a,
          "voxel_size"_a, "dims"_a, "threads"_a = 1, "exact"_a = true,
          "Estimated bytes focal_accumulate needs (cheap bound, or brick-resolution pre-pass).");
    m.def("focal_sample", &focal_sample, "keys"_a, "values"_a, "dims"_a, "bounds_min"_a, "voxel_size"_a,
          "points"_a, "method"_a = "trilinear", "fill"_a = 0.0f, "threads"_a = 1,
          "Nearest or trilinear lookup of per-voxel values at world points (sorted flat keys).");
}
