//! The wire to the autopilot: UDP (PX4 SITL, a radio modem bridge) or a serial port
//! (the Pi's UART to a Pixhawk), behind one type.
//!
//! Address forms, as MAVLink tools write them:
//! - `udpin:HOST:PORT`: bind there and answer whoever sent last (the companion side of
//!   PX4 SITL is `udpin:0.0.0.0:14540`),
//! - `udpout:HOST:PORT`: send there from an ephemeral port (a ground station),
//! - `udp:BIND_HOST:BIND_PORT->PEER_HOST:PEER_PORT`: bind one port, send to a fixed peer
//!   (how PX4 SITL itself talks: bound to 14580, sending to 14540),
//! - `serial:/dev/ttyAMA0:921600`.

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
    Udp {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
        reply_to_sender: bool,
    },
    Serial(Box<dyn serialport::SerialPort>),
}

/// An open link.
pub struct Link {
    transport: Transport,
    pub address: LinkAddress,
}

impl Link {
    pub fn open(address: &LinkAddress) -> io::Result<Self> {
        let transport = match address {
            LinkAddress::UdpIn(bind) => Transport::Udp {
                socket: UdpSocket::bind(bind)?,
                peer: None,
                reply_to_sender: true,
            },
            LinkAddress::UdpOut(peer) => {
                let any: SocketAddr = if peer.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }
                    .parse()
                    .unwrap();
                Transport::Udp {
                    socket: UdpSocket::bind(any)?,
                    peer: Some(*peer),
                    reply_to_sender: false,
                }
            }
            LinkAddress::UdpPeer { bind, peer } => Transport::Udp {
                socket: UdpSocket::bind(bind)?,
                peer: Some(*peer),
                reply_to_sender: false,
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
        })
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
            Transport::Udp {
                socket,
                peer,
                reply_to_sender,
            } => {
                socket.set_read_timeout(Some(timeout))?;
                udp_received(socket.recv_from(buf), peer, *reply_to_sender)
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

    /// What is already waiting, without blocking (0: nothing). Lock-step uses it to take
    /// exactly what the other side sent before it said it was done.
    pub fn try_recv(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match &mut self.transport {
            Transport::Udp {
                socket,
                peer,
                reply_to_sender,
            } => {
                socket.set_nonblocking(true)?;
                let got = socket.recv_from(buf);
                socket.set_nonblocking(false)?;
                udp_received(got, peer, *reply_to_sender)
            }
            Transport::Serial(port) => {
                if port.bytes_to_read().map_err(io::Error::other)? == 0 {
                    return Ok(0);
                }
                self.recv(buf, Duration::from_millis(1))
            }
        }
    }

    /// Sends `bytes`; on a `udpin` link before anyone has spoken, there is nobody to send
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

/// What a UDP receive gave: the bytes' length (and, on a `udpin` link, the peer to answer),
/// or 0 for nothing this time: no datagram yet, a signal (SIGTERM on shutdown) interrupting
/// the wait (the caller's loop decides), or the ICMP refusal a previous send to a closed
/// port reports here on Linux (not a failure of ours).
fn udp_received(
    got: io::Result<(usize, SocketAddr)>,
    peer: &mut Option<SocketAddr>,
    reply_to_sender: bool,
) -> io::Result<usize> {
    match got {
        Ok((n, from)) => {
            if reply_to_sender {
                *peer = Some(from);
            }
            Ok(n)
        }
        Err(e)
            if matches!(
                e.kind(),
                io::ErrorKind::WouldBlock
                    | io::ErrorKind::TimedOut
                    | io::ErrorKind::Interrupted
                    | io::ErrorKind::ConnectionRefused
            ) =>
        {
            Ok(0)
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
    fn udpin_answers_the_last_sender() {
        let mut a = Link::open(&"udpin:127.0.0.1:0".parse().unwrap()).unwrap();
        let addr = a.local_addr().unwrap();
        let mut b = Link::open(&LinkAddress::UdpOut(addr)).unwrap();
        assert!(!a.send(b"early").unwrap(), "nobody to answer yet");
        assert!(b.send(b"ping").unwrap());
        let mut buf = [0u8; 16];
        assert_eq!(a.recv(&mut buf, Duration::from_secs(1)).unwrap(), 4);
        assert!(a.send(b"pong").unwrap());
        assert_eq!(b.recv(&mut buf, Duration::from_secs(1)).unwrap(), 4);
        assert_eq!(&buf[..4], b"pong");
        assert_eq!(a.recv(&mut buf, Duration::from_millis(5)).unwrap(), 0);
    }

    #[test]
    fn a_missing_serial_port_is_a_clear_error() {
        let e = Link::open(&"serial:/dev/does-not-exist:921600".parse().unwrap())
            .err()
            .unwrap();
        assert!(e.to_string().contains("/dev/does-not-exist"), "{e}");
    }
}
