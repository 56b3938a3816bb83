// What `kernels/dprost.cu` needs to compile as plain host C++ (`c++ -include kernels/host.h -x c++`), so
// that the tests can run its kernels on a machine without a GPU: the qualifiers vanish, the thread indices are
// per OS thread (tests launch from several at once), `dprost_host_thread` sets them before the caller
// runs one thread of a launch on the same OS thread, and the atomics are plain (a launch's threads run one
// after another).

#include <math.h>
#include <stdint.h>

struct dim3 {
    unsigned x, y, z;
};

#define __global__
#define __device__

static thread_local dim3 blockIdx, blockDim, threadIdx;

// Makes the next kernel call thread `thread` of block `block` in blocks of `dim` threads (one-dimensional).
extern "C" void dprost_host_thread(unsigned block, unsigned dim, unsigned thread) {
    blockIdx = dim3{block, 0, 0};
    blockDim = dim3{dim, 1, 1};
    threadIdx = dim3{thread, 0, 0};
}

static inline uint32_t atomicOr(uint32_t* address, uint32_t value) {
    uint32_t old = *address;
    *address = old | value;
    return old;
}
