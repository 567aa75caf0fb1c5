//! Turns Nagle's algorithm off on every TCP socket of this process.
//!
//! roslibrust 0.26 ignores TCPROS's `tcp_nodelay` and never sets `TCP_NODELAY` (upstream
//! issue RosLibRust/roslibrust#114). With Nagle on, a small message waits for the ACK of the
//! one before, and Linux delays ACKs up to 40 ms: measured here, joint states at 100 Hz then
//! arrive up to 48 ms apart and commands bunch up. Until the library sets it per connection,
//! the ROS threads call [`set_on_all_tcp_sockets`] periodically, so connections made since
//! (subscribers joining, reconnects) get it within one period. Non-TCP descriptors (files,
//! Unix sockets, iceoryx2's) are left alone.

use std::os::fd::RawFd;

/// Sets `TCP_NODELAY` on each TCP socket this process has open; returns how many were
/// newly set.
pub fn set_on_all_tcp_sockets() -> usize {
    let Ok(entries) = std::fs::read_dir("/proc/self/fd") else {
        return 0;
    };
    let mut changed = 0;
    for entry in entries.flatten() {
        let Some(fd) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<RawFd>().ok())
        else {
            continue;
        };
        if is_tcp_socket(fd) && set_nodelay(fd) {
            changed += 1;
        }
    }
    changed
}

fn int_option(fd: RawFd, level: libc::c_int, name: libc::c_int) -> Option<libc::c_int> {
    let mut value: libc::c_int = 0;
    let mut len = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
    // SAFETY: value and len are valid out-pointers of the right size; a descriptor that is
    // not a socket (or already closed) only makes the call fail.
    let rc = unsafe {
        libc::getsockopt(
            fd,
            level,
            name,
            (&mut value as *mut libc::c_int).cast(),
            &mut len,
        )
    };
    (rc == 0).then_some(value)
}

fn is_tcp_socket(fd: RawFd) -> bool {
    let domain = int_option(fd, libc::SOL_SOCKET, libc::SO_DOMAIN);
    let kind = int_option(fd, libc::SOL_SOCKET, libc::SO_TYPE);
    matches!(domain, Some(libc::AF_INET | libc::AF_INET6)) && kind == Some(libc::SOCK_STREAM)
}

/// Sets it unless already set; whether it changed.
fn set_nodelay(fd: RawFd) -> bool {
    if int_option(fd, libc::IPPROTO_TCP, libc::TCP_NODELAY) != Some(0) {
        return false;
    }
    let one: libc::c_int = 1;
    // SAFETY: a valid pointer to an int of the size given.
    let rc = unsafe {
        libc::setsockopt(
            fd,
            libc::IPPROTO_TCP,
            libc::TCP_NODELAY,
            (&one as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    rc == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::fd::AsRawFd;

    #[test]
    fn tcp_sockets_get_nodelay_and_others_are_left_alone() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let client = std::net::TcpStream::connect(listener.local_addr().unwrap()).unwrap();
        let (server, _) = listener.accept().unwrap();
        assert!(!client.nodelay().unwrap());
        let n = set_on_all_tcp_sockets();
        assert!(n >= 2, "client and server side: {n}");
        assert!(client.nodelay().unwrap() && server.nodelay().unwrap());
        let (a, _b) = std::os::unix::net::UnixStream::pair().unwrap();
        assert!(!is_tcp_socket(a.as_raw_fd()));
        assert_eq!(set_on_all_tcp_sockets(), 0, "nothing left to set");
    }
}
