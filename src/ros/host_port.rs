//! A TCP port on the host's network, served from inside `ipiv run`'s private network namespace:
//! the launcher binds it outside, before it enters the namespace, and hands the listening socket
//! down (inherited; its descriptor number in [`FD_ENV`]) — a socket stays in the namespace it was
//! made in — and the live view inside relays each connection to its own server there. So
//! Foxglove on the host reaches a view whose DDS side never leaves the namespace.

use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::os::fd::{AsRawFd, FromRawFd, IntoRawFd};

use crate::error::{Error, Result};

/// The environment variable naming the inherited listening socket's descriptor.
pub const FD_ENV: &str = "IPIV_HOST_LISTENER_FD";

/// A listener on `addr` that processes started from here inherit (close-on-exec cleared).
pub fn bind_inheritable(addr: SocketAddr) -> Result<TcpListener> {
    let listener = TcpListener::bind(addr)
        .map_err(|e| Error::process(format!("listening on {addr}"), e.to_string()))?;
    // SAFETY: fcntl on a descriptor this function owns; no memory is involved.
    let rc = unsafe { libc::fcntl(listener.as_raw_fd(), libc::F_SETFD, 0) };
    if rc != 0 {
        return Err(Error::process(
            format!("handing {addr} to the live view"),
            std::io::Error::last_os_error().to_string(),
        ));
    }
    Ok(listener)
}

/// The listener handed down through [`FD_ENV`], if there is one; an error if the variable names
/// something that is not a listening TCP socket.
pub fn inherited() -> Result<Option<TcpListener>> {
    match std::env::var(FD_ENV) {
        Ok(text) => listener_at(&text).map(Some),
        Err(_) => Ok(None),
    }
}

/// The listening TCP socket at descriptor `text` (a [`FD_ENV`] value), or why not.
fn listener_at(text: &str) -> Result<TcpListener> {
    let bad = |why: &str| Error::invalid(FD_ENV, format!("{text:?}: {why}"));
    let fd: i32 = text
        .trim()
        .parse()
        .map_err(|_| bad("not a descriptor number"))?;
    if fd < 3 {
        return Err(bad("not a descriptor number above stderr"));
    }
    let mut listening: libc::c_int = 0;
    let mut len = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
    // SAFETY: getsockopt writes at most `len` bytes into `listening`, which is that large; on a
    // descriptor that is not a socket it fails without writing.
    let rc = unsafe {
        libc::getsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_ACCEPTCONN,
            (&mut listening as *mut libc::c_int).cast(),
            &mut len,
        )
    };
    if rc != 0 || listening == 0 {
        return Err(bad("not a listening socket"));
    }
    // SAFETY: `fd` is an open listening socket (checked above) that nothing else in this
    // process uses: it was inherited for this listener alone.
    let listener = unsafe { TcpListener::from_raw_fd(fd) };
    if listener.local_addr().is_err() {
        let _ = listener.into_raw_fd(); // not ours to close
        return Err(bad("not a TCP socket"));
    }
    Ok(listener)
}

/// Relays every connection `listener` accepts to `to`, both ways, each on threads of its own,
/// for as long as the process runs.
pub fn relay(listener: TcpListener, to: SocketAddr) -> Result<()> {
    std::thread::Builder::new()
        .name("host-port-relay".into())
        .spawn(move || {
            for client in listener.incoming() {
                let client = match client {
                    Ok(c) => c,
                    Err(e) => {
                        tracing::warn!("the live view's host port: {e}");
                        continue;
                    }
                };
                match TcpStream::connect(to) {
                    Ok(server) => pipe(client, server),
                    Err(e) => tracing::warn!("relaying a connection to {to}: {e}"),
                }
            }
        })
        .map_err(|e| Error::process("the live view's relay thread", e.to_string()))?;
    Ok(())
}

/// Copies `a` → `b` and `b` → `a` until either side closes.
fn pipe(a: TcpStream, b: TcpStream) {
    let _ = a.set_nodelay(true);
    let _ = b.set_nodelay(true);
    for (from, to) in [(&a, &b), (&b, &a)] {
        let (Ok(mut from), Ok(mut to)) = (from.try_clone(), to.try_clone()) else {
            return;
        };
        std::thread::spawn(move || {
            let _ = std::io::copy(&mut from, &mut to);
            let _ = to.shutdown(Shutdown::Write);
            let _ = from.shutdown(Shutdown::Read);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};

    #[test]
    fn a_relayed_connection_carries_bytes_both_ways() {
        let server = TcpListener::bind("127.0.0.1:0").unwrap();
        let to = server.local_addr().unwrap();
        let outer = bind_inheritable("127.0.0.1:0".parse().unwrap()).unwrap();
        let outer_addr = outer.local_addr().unwrap();
        relay(outer, to).unwrap();
        let echo = std::thread::spawn(move || {
            let (mut s, _) = server.accept().unwrap();
            let mut buf = [0u8; 5];
            s.read_exact(&mut buf).unwrap();
            s.write_all(&buf.map(|b| b.to_ascii_uppercase())).unwrap();
        });
        let mut c = TcpStream::connect(outer_addr).unwrap();
        c.write_all(b"hello").unwrap();
        let mut back = [0u8; 5];
        c.read_exact(&mut back).unwrap();
        assert_eq!(&back, b"HELLO");
        echo.join().unwrap();
    }

    #[test]
    fn a_descriptor_that_is_not_a_listener_is_refused_by_name() {
        let file = tempfile::tempfile().unwrap();
        let listening = TcpListener::bind("127.0.0.1:0").unwrap();
        let fd = listening.into_raw_fd();
        let back = listener_at(&fd.to_string()).unwrap();
        assert!(back.local_addr().is_ok());
        for (value, why) in [
            ("x", "not a descriptor number"),
            ("1", "above stderr"),
            (&file.as_raw_fd().to_string()[..], "not a listening socket"),
        ] {
            let e = listener_at(value).unwrap_err().to_string();
            assert!(e.contains(FD_ENV) && e.contains(why), "{e}");
        }
    }
}
