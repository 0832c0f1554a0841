/* subprocess.h - run a piece of a C test in a forked child (issue 10): a
 * crash (SIGSEGV, abort) or a hang there fails the test with a message
 * instead of ending it. The child's stdout and stderr go to a file the
 * parent reads back. Include after test_util.h. FM_TEST_TIME_SCALE (a
 * whole number, default 1) multiplies every time limit: under Valgrind a
 * child that builds kernels anew needs ~20.
 *
 * A child forked after the library's first OpenCL call gets FM_ERR_FORKED
 * from it (flowmotion.h, FORK): tests that run OpenCL in children must make
 * no OpenCL call in the parent before forking them. */
#ifndef FM_TEST_SUBPROCESS_H
#define FM_TEST_SUBPROCESS_H
#include <errno.h>
#include <signal.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

typedef struct {
    int status;      /* waitpid status; meaningful when !timed_out */
    int timed_out;   /* the child was killed after the time limit */
    char out[16384]; /* its stdout + stderr (truncated) */
} fm_child_result;

/* Run fn(arg) in a child; its return value is the exit status (through
 * exit(), so that LeakSanitizer checks the child in the sanitizer build).
 * Waits at most `seconds`, then kills the child. */
static void fm_test_child(int (*fn)(void *), void *arg, int seconds, fm_child_result *r)
{
    const char *scale = getenv("FM_TEST_TIME_SCALE");
    if (scale && atoi(scale) > 1)
        seconds *= atoi(scale);
    char path[] = "/tmp/fm_test_child_XXXXXX";
    const int fd = mkstemp(path);
    memset(r, 0, sizeof *r);
    if (fd < 0) {
        perror("mkstemp");
        exit(2);
    }
    unlink(path);
    fflush(stdout);
    fflush(stderr);
    const pid_t pid = fork();
    if (pid < 0) {
        perror("fork");
        exit(2);
    }
    if (pid == 0) {
        dup2(fd, 1);
        dup2(fd, 2);
        alarm((unsigned)seconds + 5); /* in case the parent is gone */
        fm_test_failures = 0;         /* the child's own count (test_util.h) */
        exit(fn(arg));
    }
    const struct timespec tick = {0, 20 * 1000 * 1000};
    for (long waited = 0;; waited += 20) {
        const pid_t w = waitpid(pid, &r->status, WNOHANG);
        if (w == pid)
            break;
        if (w < 0 && errno != EINTR) {
            perror("waitpid");
            exit(2);
        }
        if (waited >= 1000L * seconds) {
            kill(pid, SIGKILL);
            waitpid(pid, &r->status, 0);
            r->timed_out = 1;
            break;
        }
        nanosleep(&tick, NULL);
    }
    const off_t n = lseek(fd, 0, SEEK_END);
    lseek(fd, 0, SEEK_SET);
    const size_t want = n > 0 ? ((size_t)n < sizeof r->out ? (size_t)n : sizeof r->out - 1) : 0;
    const ssize_t got = want ? read(fd, r->out, want) : 0;
    r->out[got > 0 ? (size_t)got : 0] = '\0';
    close(fd);
}

/* 1 if the child exited normally with status 0; otherwise prints why */
static int fm_test_child_ok(const fm_child_result *r, const char *what)
{
    if (!r->timed_out && WIFEXITED(r->status) && WEXITSTATUS(r->status) == 0)
        return 1;
    if (r->timed_out)
        fprintf(stderr, "%s: the child hung (killed after the time limit)\n", what);
    else if (WIFSIGNALED(r->status))
        fprintf(stderr, "%s: the child died of signal %d (%s)\n", what, WTERMSIG(r->status),
                strsignal(WTERMSIG(r->status)));
    else
        fprintf(stderr, "%s: the child exited with status %d\n", what, WEXITSTATUS(r->status));
    fprintf(stderr, "  its output:\n%s\n", r->out);
    return 0;
}

/* lines of s containing needle */
static int fm_test_count_lines(const char *s, const char *needle)
{
    int n = 0;
    while (*s) {
        const char *e = strchr(s, '\n');
        const size_t len = e ? (size_t)(e - s) : strlen(s);
        char line[1024];
        const size_t k = len < sizeof line - 1 ? len : sizeof line - 1;
        memcpy(line, s, k);
        line[k] = '\0';
        n += strstr(line, needle) != NULL;
        s += len + (e != NULL);
    }
    return n;
}
#endif
