//! The wire to the autopilot: UDP (PX4 SITL, a radio modem bridge) or a serial port
//! (the Pi's UART to a Pixhawk), behind one type.
//!
//! Address forms, as MAVLink tools write them:
//! - `udpin:HOST:PORT`: bind there, hear anyone until the caller locks the link to one
//!   sender ([`Link::lock_peer`], the autopilot once identified), then that sender only
//!   (the companion side of PX4 SITL is `udpin:127.0.0.1:14540`),
//! - `udpout:HOST:PORT`: send there from an ephemeral port (a ground station),
//! - `udp:BIND_HOST:BIND_PORT->PEER_HOST:PEER_PORT`: bind one port, send to a fixed peer
//!   (how PX4 SITL itself talks: bound to 14580, sending to 14540),
//! - `serial:/dev/ttyAMA0:921600`.
//!
//! Invariant: once a UDP link has a peer (fixed, or locked), a datagram from any other
//! address is counted in [`Link::foreign_datagrams`] and dropped before anyone decodes it,
//! so a host that can reach the port cannot inject frames or redirect our replies.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::time::Duration;

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkAddress {
    UdpIn(SocketAddr),
    UdpOut(SocketAddr),
    UdpPeer { bind: SocketAddr, peer: SocketAddr },
    Serial { path: String, baud: u32 },
}

fn socket_addr(s: &str, what: &str) -> Result<SocketAddr, String> {
    s.to_socket_addrs()
        .map_err(|e| format!("{what} `{s}`: {e}"))?
        .next()
        .ok_or_else(|| format!("{what} `{s}` resolves to nothing"))
}

impl std::str::FromStr for LinkAddress {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (scheme, rest) = s
            .split_once(':')
            .ok_or_else(|| format!("link `{s}`: expected SCHEME:ADDRESS"))?;
        match scheme {
            "udpin" => Ok(LinkAddress::UdpIn(socket_addr(rest, "udpin address")?)),
            "udpout" => Ok(LinkAddress::UdpOut(socket_addr(rest, "udpout address")?)),
            "udp" => {
                let (bind, peer) = rest
                    .split_once("->")
                    .ok_or_else(|| format!("link `{s}`: expected udp:BIND_HOST:PORT->PEER_HOST:PORT"))?;
                Ok(LinkAddress::UdpPeer {
                    bind: socket_addr(bind, "bind address")?,
                    peer: socket_addr(peer, "peer address")?,
                })
            }
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| format!("link `{s}`: expected serial:PATH:BAUD"))?;
                let baud = baud
                    .parse()
                    .map_err(|_| format!("link `{s}`: baud `{baud}` is not a number"))?;
                Ok(LinkAddress::Serial {
                    path: path.to_string(),
                    baud,
                })
            }
            other => Err(format!(
                "link `{s}`: unknown scheme `{other}` (udpin, udpout, udp, serial)"
            )),
        }
    }
}

impl std::fmt::Display for LinkAddress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkAddress::UdpIn(a) => write!(f, "udpin:{a}"),
            LinkAddress::UdpOut(a) => write!(f, "udpout:{a}"),
            LinkAddress::UdpPeer { bind, peer } => write!(f, "udp:{bind}->{peer}"),
            LinkAddress::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

enum Transport {
    /// `peer`: the only address heard and answered; `None` on a `udpin` link not locked yet.
    Udp {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
    },
    Serial(Box<dyn serialport::SerialPort>),
}

/// An open link.
pub struct Link {
    transport: Transport,
    pub address: LinkAddress,
    /// Where the last datagram came from (UDP), for the caller to lock onto.
    last_source: Option<SocketAddr>,
    /// Datagrams dropped because they came from an address other than the peer.
    pub foreign_datagrams: u64,
    /// The newest foreign sender, for the log.
    pub last_foreign: Option<SocketAddr>,
}

impl Link {
    pub fn open(address: &LinkAddress) -> io::Result<Self> {
        let transport = match address {
            LinkAddress::UdpIn(bind) => Transport::Udp {
                socket: UdpSocket::bind(bind)?,
                peer: None,
            },
            LinkAddress::UdpOut(peer) => {
                let any: SocketAddr = if peer.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }
                    .parse()
                    .unwrap();
                Transport::Udp {
                    socket: UdpSocket::bind(any)?,
                    peer: Some(*peer),
                }
            }
            LinkAddress::UdpPeer { bind, peer } => Transport::Udp {
                socket: UdpSocket::bind(bind)?,
                peer: Some(*peer),
            },
            LinkAddress::Serial { path, baud } => Transport::Serial(
                serialport::new(path, *baud)
                    .timeout(Duration::from_millis(10))
                    .open()
                    .map_err(|e| io::Error::other(format!("{path}: {e}")))?,
            ),
        };
        Ok(Self {
            transport,
            address: address.clone(),
            last_source: None,
            foreign_datagrams: 0,
            last_foreign: None,
        })
    }

    /// Where the last datagram came from (UDP only).
    pub fn last_source(&self) -> Option<SocketAddr> {
        self.last_source
    }

    /// From now on hears and answers `peer` only (a `udpin` link's autopilot, once
    /// identified). Returns false if the link already had a peer (it is not moved).
    pub fn lock_peer(&mut self, peer: SocketAddr) -> bool {
        match &mut self.transport {
            Transport::Udp { peer: p @ None, .. } => {
                *p = Some(peer);
                true
            }
            _ => false,
        }
    }

    /// The peer a UDP link hears and answers, if it has one.
    pub fn peer(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::Udp { peer, .. } => *peer,
            Transport::Serial(_) => None,
        }
    }

    /// Whether bytes arrive as a stream (frames may split across reads).
    pub fn is_stream(&self) -> bool {
        matches!(self.transport, Transport::Serial(_))
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::Udp { socket, .. } => socket.local_addr().ok(),
            Transport::Serial(_) => None,
        }
    }

    /// Waits up to `timeout` for bytes; `Ok(0)` when none came.
    pub fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        let timeout = timeout.max(Duration::from_millis(1));
        match &mut self.transport {
            Transport::Udp { socket, peer } => {
                socket.set_read_timeout(Some(timeout))?;
                loop {
                    match udp_received(socket.recv_from(buf), *peer)? {
                        Received::Foreign(from) => {
                            self.foreign_datagrams += 1;
                            self.last_foreign = Some(from);
                        }
                        Received::Bytes(n, from) => {
                            self.last_source = from;
                            return Ok(n);
                        }
                    }
                }
            }
            Transport::Serial(port) => {
                port.set_timeout(timeout).map_err(io::Error::other)?;
                match port.read(buf) {
                    Ok(n) => Ok(n),
                    Err(e) if matches!(e.kind(), io::ErrorKind::TimedOut | io::ErrorKind::Interrupted) => {
                        Ok(0)
                    }
                    Err(e) => Err(e),
                }
            }
        }
    }

    /// Everything the link delivers now, each with its sender, onto `into`: waits up to
    /// `within` for the first bytes (zero: not at all), then takes whatever else is already
    /// waiting. A node's wait and its turn both read this way, so what woke it and what
    /// came with it are taken together.
    pub fn take(
        &mut self,
        within: Duration,
        into: &mut Vec<(Vec<u8>, Option<SocketAddr>)>,
    ) -> io::Result<()> {
        let mut buf = [0u8; 4096];
        if !within.is_zero() {
            let n = self.recv(&mut buf, within)?;
            if n == 0 {
                return Ok(());
            }
            into.push((buf[..n].to_vec(), self.last_source));
        }
        loop {
            let n = self.try_recv(&mut buf)?;
            if n == 0 {
                return Ok(());
            }
            into.push((buf[..n].to_vec(), self.last_source));
        }
    }

    /// What is already waiting, without blocking (0: nothing). Lock-step uses it to take
    /// exactly what the other side sent before it said it was done.
    pub fn try_recv(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match &mut self.transport {
            Transport::Udp { socket, peer } => {
                socket.set_nonblocking(true)?;
                let got = loop {
                    match udp_received(socket.recv_from(buf), *peer) {
                        Ok(Received::Foreign(from)) => {
                            self.foreign_datagrams += 1;
                            self.last_foreign = Some(from);
                        }
                        Ok(Received::Bytes(n, from)) => {
                            self.last_source = from;
                            break Ok(n);
                        }
                        Err(e) => break Err(e),
                    }
                };
                socket.set_nonblocking(false)?;
                got
            }
            Transport::Serial(port) => {
                if port.bytes_to_read().map_err(io::Error::other)? == 0 {
                    return Ok(0);
                }
                self.recv(buf, Duration::from_millis(1))
            }
        }
    }

    /// Sends `bytes`; on a `udpin` link not locked to a peer yet, there is nobody to send
    /// to and the bytes are dropped (returns false).
    pub fn send(&mut self, bytes: &[u8]) -> io::Result<bool> {
        match &mut self.transport {
            Transport::Udp { socket, peer, .. } => match peer {
                Some(p) => match socket.send_to(bytes, *p) {
                    Ok(_) => Ok(true),
                    Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(false),
                    Err(e) => Err(e),
                },
                None => Ok(false),
            },
            Transport::Serial(port) => {
                port.write_all(bytes)?;
                Ok(true)
            }
        }
    }
}

enum Received {
    /// `n` bytes from `from` (`None`: nothing this time).
    Bytes(usize, Option<SocketAddr>),
    /// A datagram from an address other than the peer: dropped.
    Foreign(SocketAddr),
}

/// What a UDP receive gave: the bytes' length and sender, a foreign datagram, or 0 for
/// nothing this time: no datagram yet, a signal (SIGTERM on shutdown) interrupting the
/// wait (the caller's loop decides), or the ICMP refusal a previous send to a closed port
/// reports here on Linux (not a failure of ours).
fn udp_received(got: io::Result<(usize, SocketAddr)>, peer: Option<SocketAddr>) -> io::Result<Received> {
    match got {
        Ok((_, from)) if peer.is_some_and(|p| p != from) => Ok(Received::Foreign(from)),
        Ok((n, from)) => Ok(Received::Bytes(n, Some(from))),
        Err(e)
            if matches!(
                e.kind(),
                io::ErrorKind::WouldBlock
                    | io::ErrorKind::TimedOut
                    | io::ErrorKind::Interrupted
                    | io::ErrorKind::ConnectionRefused
            ) =>
        {
            Ok(Received::Bytes(0, None))
        }
        Err(e) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_parse_and_bad_ones_say_why() {
        assert_eq!(
            "udpin:0.0.0.0:14540".parse::<LinkAddress>().unwrap().to_string(),
            "udpin:0.0.0.0:14540"
        );
        assert_eq!(
            "udp:127.0.0.1:14580->127.0.0.1:14540"
                .parse::<LinkAddress>()
                .unwrap(),
            LinkAddress::UdpPeer {
                bind: "127.0.0.1:14580".parse().unwrap(),
                peer: "127.0.0.1:14540".parse().unwrap()
            }
        );
        assert_eq!(
            "serial:/dev/ttyAMA0:921600".parse::<LinkAddress>().unwrap(),
            LinkAddress::Serial {
                path: "/dev/ttyAMA0".into(),
                baud: 921600
            }
        );
        assert!(
            "tcp:1.2.3.4:5"
                .parse::<LinkAddress>()
                .unwrap_err()
                .contains("unknown scheme")
        );
        assert!(
            "serial:/dev/ttyS0:fast"
                .parse::<LinkAddress>()
                .unwrap_err()
                .contains("baud")
        );
    }

    #[test]
    fn udpin_answers_only_the_peer_it_was_locked_to_and_counts_the_rest() {
        let mut a = Link::open(&"udpin:127.0.0.1:0".parse().unwrap()).unwrap();
        let addr = a.local_addr().unwrap();
        let mut b = Link::open(&LinkAddress::UdpOut(addr)).unwrap();
        let mut intruder = Link::open(&LinkAddress::UdpOut(addr)).unwrap();
        assert!(!a.send(b"early").unwrap(), "nobody to answer yet");
        assert!(b.send(b"ping").unwrap());
        let mut buf = [0u8; 16];
        assert_eq!(a.recv(&mut buf, Duration::from_secs(1)).unwrap(), 4);
        assert!(
            !a.send(b"pong").unwrap(),
            "hearing is not answering: not locked yet"
        );
        assert!(a.lock_peer(a.last_source().unwrap()));
        assert!(
            !a.lock_peer(intruder.local_addr().unwrap()),
            "a lock is not moved"
        );
        assert!(a.send(b"pong").unwrap());
        assert_eq!(b.recv(&mut buf, Duration::from_secs(1)).unwrap(), 4);
        assert_eq!(&buf[..4], b"pong");
        // The intruder's datagrams are counted and dropped; the peer's still come through.
        intruder.send(b"spoof").unwrap();
        intruder.send(b"spoof").unwrap();
        b.send(b"real").unwrap();
        assert_eq!(a.recv(&mut buf, Duration::from_secs(1)).unwrap(), 4);
        assert_eq!(&buf[..4], b"real");
        assert_eq!(a.foreign_datagrams, 2);
        assert_eq!(
            a.last_foreign.map(|f| f.port()),
            intruder.local_addr().map(|l| l.port())
        );
        assert_eq!(a.try_recv(&mut buf).unwrap(), 0);
    }

    #[test]
    fn a_fixed_peer_link_hears_nobody_else() {
        let mut a = Link::open(&"udpin:127.0.0.1:0".parse().unwrap()).unwrap();
        let mut b = Link::open(&LinkAddress::UdpOut(a.local_addr().unwrap())).unwrap();
        let intruder = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        b.send(b"hello").unwrap();
        let mut buf = [0u8; 16];
        a.recv(&mut buf, Duration::from_secs(1)).unwrap();
        assert!(a.lock_peer(a.last_source().unwrap()));
        let b_addr = SocketAddr::new("127.0.0.1".parse().unwrap(), b.local_addr().unwrap().port());
        intruder.send_to(b"spoof", b_addr).unwrap();
        a.send(b"ok").unwrap();
        assert_eq!(b.recv(&mut buf, Duration::from_secs(1)).unwrap(), 2);
        assert_eq!(&buf[..2], b"ok");
        assert_eq!(b.foreign_datagrams, 1);
    }

    #[test]
    fn a_missing_serial_port_is_a_clear_error() {
        let e = Link::open(&"serial:/dev/does-not-exist:921600".parse().unwrap())
            .err()
            .unwrap();
        assert!(e.to_string().contains("/dev/does-not-exist"), "{e}");
    }
}
