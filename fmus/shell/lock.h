/* One process-wide mutex, in what every platform's C compiler has: a Windows slim
 * reader/writer lock, used exclusively (MSVC and MinGW; no winpthreads DLL to ship, and unlike
 * a critical section it has a static initialiser), or a POSIX mutex. Only the registry of live
 * instances in instance.c uses it. */
#ifndef LOCK_H
#define LOCK_H

#ifdef _WIN32
#define WIN32_LEAN_AND_MEAN
#include <windows.h>

typedef SRWLOCK Lock;
#define LOCK_INITIALIZER SRWLOCK_INIT
static void lock_acquire(Lock *lock) { AcquireSRWLockExclusive(lock); }
static void lock_release(Lock *lock) { ReleaseSRWLockExclusive(lock); }

#else
#include <pthread.h>

typedef pthread_mutex_t Lock;
#define LOCK_INITIALIZER PTHREAD_MUTEX_INITIALIZER
static void lock_acquire(Lock *lock) { pthread_mutex_lock(lock); }
static void lock_release(Lock *lock) { pthread_mutex_unlock(lock); }
#endif

/* Loads and stores of a pointer that another thread may write meanwhile, for the registry's
 * lock-free reads: GCC's and Clang's builtins (MinGW's too), or Windows' interlocked calls. */
#if defined(__GNUC__)
#define ATOMIC_LOAD_ACQUIRE(p) __atomic_load_n((p), __ATOMIC_ACQUIRE)
#define ATOMIC_STORE_RELEASE(p, v) __atomic_store_n((p), (v), __ATOMIC_RELEASE)
#elif defined(_WIN32)
#define ATOMIC_LOAD_ACQUIRE(p) InterlockedCompareExchangePointer((PVOID volatile *)(p), NULL, NULL)
#define ATOMIC_STORE_RELEASE(p, v) (void)InterlockedExchangePointer((PVOID volatile *)(p), (v))
#else
#error "no atomic pointer loads and stores for this compiler"
#endif

#endif
