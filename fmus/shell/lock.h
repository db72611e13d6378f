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

#endif
