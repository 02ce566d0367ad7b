//! The live view: a small HTTP + WebSocket server on the loopback interface. `GET /` is the
//! replay viewer's page in live mode; `GET /ws` upgrades to a WebSocket on which every
//! [`TeleopEvent`](super::TeleopEvent) arrives as one JSON text message. A viewer that
//! connects mid-attempt first receives the attempt's messages so far. A viewer may send one
//! text message back, which the server keeps for the log (the browser test's report).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::error::{ExperimentError, Result};

#[derive(Default)]
struct Shared {
    /// One sender per connected viewer.
    viewers: Vec<Sender<Arc<str>>>,
    /// The messages since the current attempt's start (replayed to a new viewer).
    attempt: Vec<Arc<str>>,
    /// Text the viewers sent back.
    replies: Vec<String>,
    /// Viewer connections still open.
    open: usize,
    /// The sitting is over: each connection sends what is queued, closes, and ends.
    closing: bool,
}

/// A running live-view server (it stops with the process).
pub struct LiveServer {
    addr: SocketAddr,
    shared: Arc<Mutex<Shared>>,
}

fn lock(m: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl LiveServer {
    /// Binds `127.0.0.1:port` (0: any free port) and serves `page` at `/`.
    pub fn bind(port: u16, page: String) -> Result<Self> {
        let listener =
            TcpListener::bind(("127.0.0.1", port)).map_err(|e| ExperimentError::Teleop {
                reason: format!("binding the live view to 127.0.0.1:{port}: {e}"),
            })?;
        let addr = listener.local_addr().map_err(|e| ExperimentError::Teleop {
            reason: format!("the live view's address: {e}"),
        })?;
        let shared = Arc::new(Mutex::new(Shared::default()));
        let page: Arc<str> = page.into();
        let s = shared.clone();
        std::thread::spawn(move || {
            for stream in listener.incoming().flatten() {
                let (s, page) = (s.clone(), page.clone());
                std::thread::spawn(move || serve(stream, &s, &page));
            }
        });
        Ok(Self { addr, shared })
    }

    /// Where it listens.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Sends `json` to every viewer; `starts_attempt` begins a new replay history with it.
    pub fn send(&self, json: String, starts_attempt: bool) {
        let msg: Arc<str> = json.into();
        let mut sh = lock(&self.shared);
        if starts_attempt {
            sh.attempt.clear();
        }
        sh.attempt.push(msg.clone());
        sh.viewers.retain(|v| v.send(msg.clone()).is_ok());
    }

    /// Viewers connected now.
    pub fn viewers(&self) -> usize {
        lock(&self.shared).viewers.len()
    }

    /// Ends the viewers' connections once each has sent what is queued (waiting at most
    /// `timeout`): the sitting's last events reach the browser before the process exits.
    pub fn close(&self, timeout: Duration) {
        lock(&self.shared).closing = true;
        let t0 = std::time::Instant::now();
        while lock(&self.shared).open > 0 && t0.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The text messages viewers sent back, taken.
    pub fn take_replies(&self) -> Vec<String> {
        std::mem::take(&mut lock(&self.shared).replies)
    }
}

/// The request's path, from its head (read without consuming it).
fn request_path(stream: &TcpStream) -> Option<String> {
    let mut buf = [0u8; 2048];
    stream.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    for _ in 0..50 {
        let n = stream.peek(&mut buf).ok()?;
        let head = String::from_utf8_lossy(&buf[..n]);
        if let Some(line) = head.split("\r\n").next().filter(|_| head.contains("\r\n")) {
            let mut parts = line.split(' ');
            return match (parts.next(), parts.next()) {
                (Some("GET"), Some(p)) => Some(p.to_string()),
                _ => None,
            };
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

fn respond(mut stream: TcpStream, status: &str, kind: &str, body: &[u8]) {
    // Drain the request head so that closing does not reset the connection before the body.
    let mut head = [0u8; 4096];
    let _ = stream.read(&mut head);
    let _ = write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    );
    let _ = stream.write_all(body);
}

fn serve(stream: TcpStream, shared: &Arc<Mutex<Shared>>, page: &str) {
    match request_path(&stream).as_deref() {
        Some("/ws") => websocket(stream, shared),
        Some(p) if p == "/" || p.starts_with("/?") => respond(
            stream,
            "200 OK",
            "text/html; charset=utf-8",
            page.as_bytes(),
        ),
        Some(_) => respond(stream, "404 Not Found", "text/plain", b"not found\n"),
        None => {}
    }
}

fn websocket(stream: TcpStream, shared: &Arc<Mutex<Shared>>) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let Ok(mut ws) = tungstenite::accept(stream) else {
        return;
    };
    let (tx, rx): (Sender<Arc<str>>, Receiver<Arc<str>>) = channel();
    {
        let mut sh = lock(shared);
        for m in &sh.attempt {
            let _ = tx.send(m.clone());
        }
        sh.viewers.push(tx);
        sh.open += 1;
    }
    connection(&mut ws, &rx, shared);
    lock(shared).open -= 1;
}

fn connection(
    ws: &mut tungstenite::WebSocket<TcpStream>,
    rx: &Receiver<Arc<str>>,
    shared: &Arc<Mutex<Shared>>,
) {
    loop {
        // Everything queued, then a short wait for the viewer's own messages.
        while let Ok(m) = rx.try_recv() {
            if ws.send(tungstenite::Message::text(m.to_string())).is_err() {
                return;
            }
        }
        if lock(shared).closing {
            let _ = ws.close(None);
            let _ = ws.flush();
            return;
        }
        match ws.read() {
            Ok(tungstenite::Message::Text(t)) => lock(shared).replies.push(t.to_string()),
            Ok(tungstenite::Message::Close(_)) => return,
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) => return,
        }
    }
}
