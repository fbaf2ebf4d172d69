/* What the leaderboard does to an entry's sockets: its LD_PRELOAD shim (huggingface/competitions,
 * socket-kit.c) replaces connect() with one that always fails with ENETDOWN, so no socket of any
 * family (TCP, UDP, AF_UNIX) connects. This is the same behaviour. For the rehearsal it also
 * appends one line per attempt ("family port") to the file named by S23DR_CONNECT_LOG, if set,
 * so that `s23dr.submit check` can say whether the entry tried the network at all.
 *
 *   cc -shared -fPIC -O2 -o socket_kit.so socket_kit.c
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

static void note(const struct sockaddr *addr)
{
    const char *path = getenv("S23DR_CONNECT_LOG");
    if (path == NULL || *path == '\0')
        return;
    int fd = open(path, O_WRONLY | O_APPEND | O_CREAT, 0644);
    if (fd < 0)
        return;
    char line[64];
    int family = addr ? addr->sa_family : -1, port = 0;
    if (addr && family == AF_INET)
        port = ntohs(((const struct sockaddr_in *)addr)->sin_port);
    else if (addr && family == AF_INET6)
        port = ntohs(((const struct sockaddr_in6 *)addr)->sin6_port);
    int n = snprintf(line, sizeof line, "%d %d\n", family, port);
    if (n > 0 && write(fd, line, (size_t)n) < 0) { /* nothing to do */ }
    close(fd);
}

int connect(int fd, const struct sockaddr *addr, socklen_t len)
{
    (void)fd;
    (void)len;
    note(addr);
    errno = ENETDOWN;
    return -1;
}
