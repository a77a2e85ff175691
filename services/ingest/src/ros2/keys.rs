//! rmw_zenoh key expressions of ROS 2 topics: built, and taken apart.

use super::{Ros2Error, Ros2Type, MAX_TOPIC_LEN};

// --- Key expressions ----------------------------------------------------------------------------

/// A concrete rmw_zenoh data key, taken apart.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ros2Key {
    pub domain: u32,
    /// The ROS name, with its leading slash: `/robot1/hand_pose`.
    pub topic: String,
    /// The type, if it is one of the three this module reads.
    pub ty: Option<Ros2Type>,
    /// The DDS-mangled type name as the key has it.
    pub type_name: String,
}

/// The subscriber key of `topic` carrying `ty` on `domain`, any type hash (`*`): a publisher of
/// another distribution, whose hash differs, is still heard.
pub fn topic_key(domain: u32, topic: &str, ty: Ros2Type) -> Result<String, Ros2Error> {
    let chunks = topic_chunks(topic)?;
    Ok(format!("{domain}/{chunks}/{}/*", ty.dds_name()))
}

/// The subscriber key of `topic` on `domain` whatever its type: one subscriber for a topic that
/// may carry any of the three (the type is read back from each sample's key, [`parse_key`]).
pub fn topic_key_any_type(domain: u32, topic: &str) -> Result<String, Ros2Error> {
    let chunks = topic_chunks(topic)?;
    Ok(format!("{domain}/{chunks}/*/*"))
}

/// The key a Jazzy publisher of `ty` on `topic` writes to (with the real type hash): for
/// replays and tests that stand in for a ROS 2 node.
pub fn data_key(domain: u32, topic: &str, ty: Ros2Type) -> Result<String, Ros2Error> {
    let chunks = topic_chunks(topic)?;
    Ok(format!(
        "{domain}/{chunks}/{}/{}",
        ty.dds_name(),
        ty.type_hash()
    ))
}

/// Takes apart a concrete rmw_zenoh data key: a decimal domain, one or more topic chunks, a
/// `<pkg>::msg::dds_::<Name>_` type and a `RIHS01_<64 hex>` (or Humble's
/// `TypeHashNotSupported`) hash. `None` for anything else, wildcards included.
pub fn parse_key(key: &str) -> Option<Ros2Key> {
    let mut chunks: Vec<&str> = key.split('/').collect();
    if chunks.len() < 4 {
        return None;
    }
    let hash = chunks.pop()?;
    let type_name = chunks.pop()?;
    let domain = chunks.remove(0);
    if domain.is_empty() || !domain.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let domain: u32 = domain.parse().ok()?;
    if !is_type_hash(hash) || !is_dds_message_name(type_name) {
        return None;
    }
    let topic = format!("/{}", chunks.join("/"));
    topic_chunks(&topic).ok()?;
    Some(Ros2Key {
        domain,
        topic,
        ty: Ros2Type::from_dds_name(type_name),
        type_name: type_name.to_string(),
    })
}

/// The topic's name as key chunks (no leading slash), or why it is not a ROS 2 topic name: `/`
/// then tokens of `[A-Za-z0-9_]`, none empty, none starting with a digit (ROS's own rule,
/// `rmw_validate_full_topic_name`), so no key-expression wildcard (`*`, `$`, `#`, `?`) gets in.
fn topic_chunks(topic: &str) -> Result<&str, Ros2Error> {
    let bad = |why| Ros2Error::TopicName {
        topic: topic.to_string(),
        why,
    };
    if topic.len() > MAX_TOPIC_LEN {
        return Err(bad("longer than 255 bytes"));
    }
    let Some(chunks) = topic.strip_prefix('/') else {
        return Err(bad("it must start with `/`"));
    };
    for token in chunks.split('/') {
        if token.is_empty() {
            return Err(bad("it has an empty part (`//`, or a `/` at the end)"));
        }
        if !token
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_')
        {
            return Err(bad("its parts are letters, digits and `_`"));
        }
        if token.as_bytes()[0].is_ascii_digit() {
            return Err(bad("a part may not start with a digit"));
        }
    }
    Ok(chunks)
}

pub(super) fn is_type_hash(hash: &str) -> bool {
    if hash == "TypeHashNotSupported" {
        return true;
    }
    hash.strip_prefix("RIHS01_").is_some_and(|hex| {
        hex.len() == 64 && hex.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
    })
}

/// `<pkg>::msg::dds_::<Name>_`, with ROS's package and type name characters.
fn is_dds_message_name(name: &str) -> bool {
    let Some((package, rest)) = name.split_once("::msg::dds_::") else {
        return false;
    };
    let Some(type_name) = rest.strip_suffix('_') else {
        return false;
    };
    let ident = |s: &str| {
        s.as_bytes().first().is_some_and(u8::is_ascii_alphabetic)
            && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
    };
    ident(package) && ident(type_name)
}
