//! The parts of ROS 1's XML-RPC APIs (master and slave, <http://wiki.ros.org/ROS/Master_API>,
//! <http://wiki.ros.org/ROS/Slave_API>) that roslibrust does not expose: who publishes a
//! topic, where a node is, and the TCPROS endpoint a publisher offers for a topic.
//!
//! Each call is one HTTP POST with the same crates roslibrust itself uses (`reqwest`,
//! `serde_xmlrpc`); every ROS API answer is `(code, status message, value)` with code 1 on
//! success.

use serde::de::DeserializeOwned;

use crate::RosError;

/// Calls `method` on the XML-RPC server at `uri` and returns the value of a successful
/// `(1, message, value)` answer; `what` says in errors what was being asked.
async fn call<T: DeserializeOwned>(
    http: &reqwest::Client,
    uri: &str,
    method: &str,
    params: Vec<serde_xmlrpc::Value>,
    what: &str,
) -> Result<T, RosError> {
    let io = |e: String| RosError::Io(format!("{what} ({uri}): {e}"));
    let body = serde_xmlrpc::request_to_string(method, params).map_err(|e| io(e.to_string()))?;
    let text = http
        .post(uri)
        .body(body)
        .send()
        .await
        .map_err(|e| io(e.to_string()))?
        .text()
        .await
        .map_err(|e| io(e.to_string()))?;
    let (code, message, value) = serde_xmlrpc::response_from_str::<(i32, String, T)>(&text)
        .map_err(|e| io(e.to_string()))?;
    if code != 1 {
        return Err(io(message));
    }
    Ok(value)
}

/// The nodes the master lists as publishing `topic` (`getSystemState`).
pub async fn publishers_of(
    http: &reqwest::Client,
    master: &str,
    caller: &str,
    topic: &str,
) -> Result<Vec<String>, RosError> {
    type Entries = Vec<(String, Vec<String>)>;
    let lists: Vec<Entries> = call(
        http,
        master,
        "getSystemState",
        vec![caller.to_string().into()],
        &format!("asking the master who publishes {topic}"),
    )
    .await?;
    Ok(lists
        .first()
        .and_then(|publishers| publishers.iter().find(|(t, _)| t == topic))
        .map(|(_, nodes)| nodes.clone())
        .unwrap_or_default())
}

/// The XML-RPC URI of the node called `node` (`lookupNode`).
pub async fn node_uri(
    http: &reqwest::Client,
    master: &str,
    caller: &str,
    node: &str,
) -> Result<String, RosError> {
    call(
        http,
        master,
        "lookupNode",
        vec![caller.to_string().into(), node.to_string().into()],
        &format!("asking the master where node {node} is"),
    )
    .await
}

/// The TCPROS address `(host, port)` on which the node at `node_uri` serves `topic`
/// (`requestTopic`).
pub async fn tcpros_endpoint(
    http: &reqwest::Client,
    node_uri: &str,
    caller: &str,
    topic: &str,
) -> Result<(String, u16), RosError> {
    let protocols = serde_xmlrpc::Value::Array(vec![serde_xmlrpc::Value::Array(vec![
        "TCPROS".to_string().into(),
    ])]);
    let (protocol, host, port): (String, String, i32) = call(
        http,
        node_uri,
        "requestTopic",
        vec![
            caller.to_string().into(),
            topic.to_string().into(),
            protocols,
        ],
        &format!("asking a publisher of {topic} for a connection"),
    )
    .await?;
    let port = u16::try_from(port)
        .map_err(|_| RosError::Io(format!("{node_uri} offers {topic} on port {port}")))?;
    if protocol != "TCPROS" {
        return Err(RosError::Io(format!(
            "{node_uri} offers {topic} over {protocol}, not TCPROS"
        )));
    }
    Ok((host, port))
}

/// A TCPROS header: each `key=value` field with its length, behind the header's length
/// (<http://wiki.ros.org/ROS/TCPROS>).
fn tcpros_header(fields: &[(&str, &str)]) -> Vec<u8> {
    let mut body = Vec::new();
    for (key, value) in fields {
        let field = format!("{key}={value}");
        body.extend_from_slice(&(field.len() as u32).to_le_bytes());
        body.extend_from_slice(field.as_bytes());
    }
    let mut header = (body.len() as u32).to_le_bytes().to_vec();
    header.extend(body);
    header
}

/// The `error` field of a TCPROS header, if it has one.
fn header_error(header: &[u8]) -> Option<String> {
    let mut rest = header;
    while rest.len() >= 4 {
        let len = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        let field = rest.get(4..4 + len)?;
        if let Some(e) = field.strip_prefix(b"error=") {
            return Some(String::from_utf8_lossy(e).into_owned());
        }
        rest = &rest[4 + len..];
    }
    None
}

/// A subscription to `topic` on the node called `publisher`, without decoding: the blocking
/// TCP stream after the TCPROS handshake, from which each message comes as a little-endian
/// `u32` length and that many bytes. For measuring what a publisher delivers (`tactus bench
/// ros`) with a reader that costs next to nothing.
pub async fn raw_subscription<T: roslibrust::RosMessageType>(
    master: &str,
    caller: &str,
    publisher: &str,
    topic: &str,
) -> Result<std::net::TcpStream, RosError> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let http = reqwest::Client::new();
    let uri = node_uri(&http, master, caller, publisher).await?;
    let (host, port) = tcpros_endpoint(&http, &uri, caller, topic).await?;
    let io = |e: std::io::Error| RosError::Io(format!("TCPROS to {host}:{port} for {topic}: {e}"));
    let mut stream = tokio::net::TcpStream::connect((host.as_str(), port))
        .await
        .map_err(io)?;
    let header = tcpros_header(&[
        ("callerid", caller),
        ("topic", topic),
        ("md5sum", T::DESCRIPTION.md5sum),
        ("type", T::DESCRIPTION.ros_type_name),
        ("tcp_nodelay", "1"),
    ]);
    stream.write_all(&header).await.map_err(io)?;
    let len = stream.read_u32_le().await.map_err(io)? as usize;
    let mut answer = vec![0; len];
    stream.read_exact(&mut answer).await.map_err(io)?;
    if let Some(e) = header_error(&answer) {
        return Err(RosError::Io(format!(
            "{publisher} refused a subscription to {topic}: {e}"
        )));
    }
    let stream = stream.into_std().map_err(io)?;
    stream.set_nonblocking(false).map_err(io)?;
    Ok(stream)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tcpros_header_carries_its_fields_and_its_error() {
        let h = tcpros_header(&[("callerid", "/me"), ("error", "no such topic")]);
        assert_eq!(
            u32::from_le_bytes(h[..4].try_into().unwrap()) as usize,
            h.len() - 4
        );
        assert_eq!(&h[4..8], &12u32.to_le_bytes());
        assert_eq!(&h[8..20], b"callerid=/me");
        assert_eq!(header_error(&h[4..]).as_deref(), Some("no such topic"));
        assert_eq!(header_error(&tcpros_header(&[("md5sum", "*")])[4..]), None);
        assert_eq!(header_error(&[9, 0, 0, 0, b'e']), None, "a truncated field");
    }
}
