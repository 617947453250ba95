//! `handover health`: exits 0 when a server answers `GET /healthz` with 200, for container
//! health checks (no curl needed in the image).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use clap::Parser;

use super::CliError;
use crate::server::Config;

#[derive(Debug, Parser)]
pub struct Args {
    /// Address of the server; a wildcard address (0.0.0.0) is probed on loopback.
    #[arg(long, env = "HANDOVER_ADDR", default_value = Config::DEFAULT_ADDR)]
    pub addr: SocketAddr,
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
}

impl Args {
    pub fn run(self) -> Result<(), CliError> {
        let mut addr = self.addr;
        if addr.ip().is_unspecified() {
            addr.set_ip(if addr.is_ipv4() {
                std::net::Ipv4Addr::LOCALHOST.into()
            } else {
                std::net::Ipv6Addr::LOCALHOST.into()
            });
        }
        let timeout = Duration::from_secs_f64(self.timeout_s.clamp(0.01, 600.0));
        let unhealthy = |e: std::io::Error| CliError::Unhealthy(format!("{addr}: {e}"));
        let mut stream = TcpStream::connect_timeout(&addr, timeout).map_err(unhealthy)?;
        stream.set_read_timeout(Some(timeout)).map_err(unhealthy)?;
        stream.set_write_timeout(Some(timeout)).map_err(unhealthy)?;
        write!(
            stream,
            "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
        )
        .map_err(unhealthy)?;
        let mut head = [0u8; 12];
        stream.read_exact(&mut head).map_err(unhealthy)?;
        if &head[..9] == b"HTTP/1.1 " && &head[9..12] == b"200" {
            println!("healthy");
            Ok(())
        } else {
            Err(CliError::Unhealthy(format!(
                "{addr}: /healthz answered {:?}",
                String::from_utf8_lossy(&head)
            )))
        }
    }
}
