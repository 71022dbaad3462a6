//! Process-wide tuning of glibc's allocator for the host engine's large arrays.

/// Tunes glibc's allocator for the engine's large arrays. Programs that train or benchmark
/// (the benchmark, the command line) call this once at start, before other threads exist;
/// elsewhere (other platforms, other C libraries) it does nothing.
/// - Freed memory is kept for reuse instead of being returned to the operating system: a
///   meta-step allocates and frees hundreds of megabytes of arrays, and with glibc's defaults
///   each large one is a fresh `mmap` whose pages fault in on first touch, which costs more
///   than the arithmetic on them. Blocks of up to 1 GiB come from the heap, which is never
///   trimmed.
/// - Every thread allocates from that one heap, and 1 GiB of it is reserved up front (address
///   space; memory only where touched) and marked for transparent huge pages
///   (`madvise(MADV_HUGEPAGE)`, which the kernel honours where its THP setting is `madvise`
///   or `always`). A pass over a W^wt or over Adam's moments then takes a new TLB entry every
///   2 MiB instead of every 4 KiB.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator tuning parameters; the heap reservation only
    // allocates and frees blocks and gives the kernel advice on pages of the heap.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
        libc::mallopt(libc::M_ARENA_MAX, 1);
        reserve_heap_with_huge_pages(1 << 30);
    }
}

/// Grows the heap by about `bytes` (blocks below the mmap threshold, allocated and freed: with
/// trimming off the break stays) and advises huge pages for the 2 MiB-aligned part of the
/// growth. Where the heap cannot grow, glibc maps the blocks instead and nothing is advised.
///
/// # Safety
/// Only after [`tune_allocator`]'s thresholds are set (otherwise the blocks are mapped, or
/// the heap is trimmed again).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
unsafe fn reserve_heap_with_huge_pages(bytes: usize) {
    const BLOCK: usize = 16 << 20;
    const HUGE: usize = 2 << 20;
    // SAFETY: sbrk(0) only reads the break; the blocks are freed exactly once; madvise gets
    // a range inside the heap's mapping, between the break before and after the growth.
    unsafe {
        let start = libc::sbrk(0) as usize;
        let blocks: Vec<*mut libc::c_void> =
            (0..bytes / BLOCK).map(|_| libc::malloc(BLOCK)).collect();
        blocks.into_iter().for_each(|b| libc::free(b));
        let end = libc::sbrk(0) as usize;
        let (from, to) = (start.next_multiple_of(HUGE), end / HUGE * HUGE);
        if to > from {
            libc::madvise(from as *mut libc::c_void, to - from, libc::MADV_HUGEPAGE);
        }
    }
}
