//! A TCP port on the host's network, served from inside `ipiv run`'s private network namespace:
//! the launcher binds it outside, before it enters the namespace, and hands the listening socket
//! down (inherited; its descriptor number in [`FD_ENV`]) — a socket stays in the namespace it was
//! made in — and the live view inside relays each connection to its own server there. So
//! Foxglove on the host reaches a view whose DDS side never leaves the namespace.

use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::os::fd::{AsRawFd, FromRawFd, IntoRawFd, RawFd};
use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::error::{Error, Result};

/// The environment variable naming the inherited listening socket's descriptor.
pub const FD_ENV: &str = "IPIV_HOST_LISTENER_FD";

/// Connections relayed at once; more are closed as they come (the port may face a network).
pub const MAX_CONNECTIONS: usize = 32;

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

/// In `ipiv run` inside the namespace: the descriptor handed down through [`FD_ENV`], if any,
/// checked to be a listening socket and made close-on-exec again, so that only the child it is
/// handed to ([`hand_to`]) inherits it.
pub fn claim() -> Result<Option<RawFd>> {
    match std::env::var(FD_ENV) {
        Ok(text) => claim_fd(&text).map(Some),
        Err(_) => Ok(None),
    }
}

/// [`claim`] of the descriptor `text` names.
fn claim_fd(text: &str) -> Result<RawFd> {
    let fd = listening_fd(text)?;
    // SAFETY: fcntl on a descriptor checked to be open; no memory is involved.
    if unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) } != 0 {
        return Err(Error::invalid(
            FD_ENV,
            format!("{text:?}: {}", std::io::Error::last_os_error()),
        ));
    }
    Ok(fd)
}

/// Closes a descriptor [`claim`] gave (once the child it was handed to has its copy).
pub fn close(fd: RawFd) {
    // SAFETY: the descriptor was claimed for this hand-over alone; nothing else here uses it.
    unsafe {
        libc::close(fd);
    }
}

/// Prepares a child of the launcher: the live view (`listener` Some) inherits the claimed
/// descriptor and learns its number; every other child neither.
pub fn hand_to(cmd: &mut Command, listener: Option<RawFd>) {
    match listener {
        Some(fd) => {
            cmd.env(FD_ENV, fd.to_string());
            // SAFETY: the closure runs in the child between fork and exec and calls only
            // fcntl, which is async-signal-safe; it touches no memory of the parent's.
            unsafe {
                cmd.pre_exec(move || {
                    if libc::fcntl(fd, libc::F_SETFD, 0) == 0 {
                        Ok(())
                    } else {
                        Err(std::io::Error::last_os_error())
                    }
                });
            }
        }
        None => {
            cmd.env_remove(FD_ENV);
        }
    }
}

/// Whether [`inherited`] has taken the descriptor already.
static TAKEN: AtomicBool = AtomicBool::new(false);

/// In the live view: the listener handed down through [`FD_ENV`], if there is one (taken once;
/// later calls give None); an error if the variable names something that is not a listening
/// TCP socket. The launcher hands that descriptor to the view alone ([`claim`], [`hand_to`]),
/// so nothing else in this process owns it.
pub fn inherited() -> Result<Option<TcpListener>> {
    let Ok(text) = std::env::var(FD_ENV) else {
        return Ok(None);
    };
    if TAKEN.swap(true, Ordering::SeqCst) {
        return Ok(None);
    }
    listener_at(&text).map(Some)
}

/// The descriptor `text` names, if it is a listening socket.
fn listening_fd(text: &str) -> Result<RawFd> {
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
    Ok(fd)
}

/// The listening TCP socket at descriptor `text` (a [`FD_ENV`] value), or why not.
fn listener_at(text: &str) -> Result<TcpListener> {
    let fd = listening_fd(text)?;
    // SAFETY: `fd` is an open listening socket (checked above) that nothing else in this
    // process uses (see [`inherited`]).
    let listener = unsafe { TcpListener::from_raw_fd(fd) };
    if listener.local_addr().is_err() {
        let _ = listener.into_raw_fd(); // not ours to close
        return Err(Error::invalid(
            FD_ENV,
            format!("{text:?}: not a TCP socket"),
        ));
    }
    Ok(listener)
}

/// Relays every connection `listener` accepts to `to`, both ways, each on threads of its own,
/// for as long as the process runs; at most [`MAX_CONNECTIONS`] at once.
pub fn relay(listener: TcpListener, to: SocketAddr) -> Result<()> {
    let open = Arc::new(AtomicUsize::new(0));
    std::thread::Builder::new()
        .name("host-port-relay".into())
        .spawn(move || {
            for client in listener.incoming() {
                let client = match client {
                    Ok(c) => c,
                    Err(e) => {
                        // Out of descriptors, say: wait instead of spinning on the error.
                        tracing::warn!("the live view's host port: {e}");
                        std::thread::sleep(Duration::from_millis(100));
                        continue;
                    }
                };
                if open.load(Ordering::SeqCst) >= MAX_CONNECTIONS {
                    tracing::warn!(
                        "the live view's host port: {MAX_CONNECTIONS} connections open; closing a new one"
                    );
                    continue;
                }
                match TcpStream::connect(to) {
                    Ok(server) => pipe(client, server, &open),
                    Err(e) => tracing::warn!("relaying a connection to {to}: {e}"),
                }
            }
        })
        .map_err(|e| Error::process("the live view's relay thread", e.to_string()))?;
    Ok(())
}

/// Counts an open relayed connection while its copies run.
struct Open(Arc<AtomicUsize>);

impl Drop for Open {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Copies `a` → `b` and `b` → `a` until either side closes; when one direction ends, both
/// sockets are shut down, so the other ends too.
fn pipe(a: TcpStream, b: TcpStream, open: &Arc<AtomicUsize>) {
    let _ = a.set_nodelay(true);
    let _ = b.set_nodelay(true);
    let clones = (a.try_clone(), b.try_clone());
    let (Ok(a2), Ok(b2)) = clones else {
        let _ = a.shutdown(Shutdown::Both);
        let _ = b.shutdown(Shutdown::Both);
        return;
    };
    open.fetch_add(1, Ordering::SeqCst);
    let guard = Arc::new(Open(open.clone()));
    for (mut from, mut to) in [(a, b2), (b, a2)] {
        let guard = guard.clone();
        std::thread::spawn(move || {
            let _ = std::io::copy(&mut from, &mut to);
            let _ = to.shutdown(Shutdown::Both);
            let _ = from.shutdown(Shutdown::Both);
            drop(guard);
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
        let outer = TcpListener::bind("127.0.0.1:0").unwrap();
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
        // The server closed its side: the relay closes the client's.
        assert_eq!(c.read(&mut back).unwrap(), 0);
    }

    fn cloexec(fd: RawFd) -> bool {
        // SAFETY: fcntl F_GETFD on an open descriptor.
        unsafe { libc::fcntl(fd, libc::F_GETFD) & libc::FD_CLOEXEC != 0 }
    }

    #[test]
    fn the_host_listener_is_inherited_and_claimed_back_close_on_exec() {
        let l = bind_inheritable("127.0.0.1:0".parse().unwrap()).unwrap();
        assert!(
            !cloexec(l.as_raw_fd()),
            "bind_inheritable left close-on-exec set"
        );
        let fd = claim_fd(&l.as_raw_fd().to_string()).unwrap();
        assert_eq!(fd, l.as_raw_fd());
        assert!(cloexec(l.as_raw_fd()), "claim left it inheritable");
        // hand_to: the view's command inherits it (close-on-exec cleared in the child only),
        // every other command loses the variable.
        let probe = format!(
            "echo \"${{IPIV_HOST_LISTENER_FD:-unset}} $(readlink /proc/self/fd/{fd} | cut -c1-7)\""
        );
        let mut view = Command::new("sh");
        view.args(["-c", &probe]);
        hand_to(&mut view, Some(fd));
        let out = view.output().unwrap();
        assert_eq!(
            String::from_utf8_lossy(&out.stdout).trim(),
            format!("{fd} socket:")
        );
        let mut other = Command::new("sh");
        other.args(["-c", &probe]).env(FD_ENV, "set by a parent");
        hand_to(&mut other, None);
        let out = other.output().unwrap();
        assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "unset");
        assert!(
            cloexec(l.as_raw_fd()),
            "the parent's copy stays close-on-exec"
        );
    }

    #[test]
    fn a_descriptor_that_is_not_a_listener_is_refused_by_name() {
        let file = tempfile::tempfile().unwrap();
        let listening = TcpListener::bind("127.0.0.1:0").unwrap();
        let fd = listening.into_raw_fd();
        let back = listener_at(&fd.to_string()).unwrap();
        assert!(back.local_addr().is_ok());
        let unix_dir = tempfile::tempdir().unwrap();
        let unix = std::os::unix::net::UnixListener::bind(unix_dir.path().join("s")).unwrap();
        for (value, why) in [
            ("x", "not a descriptor number"),
            ("1", "above stderr"),
            (&file.as_raw_fd().to_string()[..], "not a listening socket"),
            (&unix.as_raw_fd().to_string()[..], "not a TCP socket"),
        ] {
            let e = listener_at(value).unwrap_err().to_string();
            assert!(e.contains(FD_ENV) && e.contains(why), "{e}");
        }
        assert!(
            unix.local_addr().is_ok(),
            "the refused descriptor stays open"
        );
    }
}
