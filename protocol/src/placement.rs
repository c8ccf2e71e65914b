//! Which planning server a robot's job goes to when several serve one Zenoh network:
//! rendezvous (highest random weight) hashing of `(server, robot)` over the live servers'
//! ids. Every party computes the same answer from the same set of live servers, a robot's
//! choice changes only when its own server leaves or a server joins that outranks it, and a
//! departing server's robots spread over the survivors instead of landing on one.
//!
//! The hash is SipHash-1-3 with a fixed key, so agents and servers built apart agree.

use std::hash::Hasher;

use siphasher::sip::SipHasher13;

/// The weight of `server` for `robot`.
pub fn weight(server: &str, robot: &str) -> u64 {
    let mut h = SipHasher13::new_with_keys(0x6f73_7670_2d72_656e, 0x6465_7a76_6f75_7321);
    // Length-prefixed so ("ab", "c") and ("a", "bc") differ.
    h.write_usize(server.len());
    h.write(server.as_bytes());
    h.write(robot.as_bytes());
    h.finish()
}

/// The live servers in the order `robot` prefers them (best first); ties broken by id.
pub fn ranked<'s>(robot: &str, servers: impl IntoIterator<Item = &'s str>) -> Vec<&'s str> {
    let mut ranked: Vec<(u64, &str)> = servers.into_iter().map(|s| (weight(s, robot), s)).collect();
    ranked.sort_by(|a, b| b.0.cmp(&a.0).then_with(|| a.1.cmp(b.1)));
    ranked.dedup_by(|a, b| a.1 == b.1);
    ranked.into_iter().map(|(_, s)| s).collect()
}

/// The server `robot` should use among `servers`, if any is live.
pub fn server_for<'s>(robot: &str, servers: impl IntoIterator<Item = &'s str>) -> Option<&'s str> {
    ranked(robot, servers).into_iter().next()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn choice_is_stable_balanced_and_moves_only_the_leavers_robots() {
        let servers = ["s1", "s2", "s3", "s4"];
        let robots: Vec<String> = (0..4000).map(|i| format!("r{i}")).collect();
        let before: Vec<&str> = robots
            .iter()
            .map(|r| server_for(r, servers).expect("a server"))
            .collect();
        // Balanced: each server gets about a quarter (±15 %).
        for s in servers {
            let n = before.iter().filter(|&&b| b == s).count();
            assert!((850..=1150).contains(&n), "{s} got {n} of 4000");
        }
        // Order of the input does not matter.
        let reversed = ["s4", "s3", "s2", "s1"];
        for (r, b) in robots.iter().zip(&before) {
            assert_eq!(server_for(r, reversed), Some(*b));
        }
        // s2 leaves: only its robots move, and they spread over the other three.
        let survivors = ["s1", "s3", "s4"];
        let mut moved_to = std::collections::BTreeMap::new();
        for (r, b) in robots.iter().zip(&before) {
            let after = server_for(r, survivors).expect("a server");
            if *b == "s2" {
                *moved_to.entry(after).or_insert(0) += 1;
            } else {
                assert_eq!(after, *b, "{r} moved although its server stayed");
            }
        }
        assert_eq!(moved_to.len(), 3, "{moved_to:?}");
        assert!(moved_to.values().all(|&n| n > 200), "{moved_to:?}");
        assert_eq!(server_for("r1", std::iter::empty::<&str>()), None);
        assert_eq!(ranked("r1", ["s1", "s1", "s2"]).len(), 2);
    }
}
