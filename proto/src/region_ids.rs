//! How regions split while the fleet works are named (the coordinator's
//! rule, which agents and tools read too). A region of the coordinator's
//! first split has the id of its index; the regions later halved from it
//! are named by their place in a binary tree under it: the low 8 bits of an
//! id are that base region, the bits above are the node's heap index minus
//! one (0 for the base region itself; node `h` has the children `2h` and
//! `2h + 1`). So any coordinator, a restarted one too, knows a split
//! region's points from its id alone, and an agent knows when its new
//! region is a part of the one it had.

/// Splitting needs at most this many base regions.
pub const MAX_BASE_REGIONS: usize = 256;

fn heap_index(id: u32) -> u64 {
    (id >> 8) as u64 + 1
}

/// The id of child `side` (0 or 1) of region `id`; `None` when the tree is
/// too deep for an id.
pub fn child_id(id: u32, side: u32) -> Option<u32> {
    let h = heap_index(id) * 2 + side as u64;
    let above = u32::try_from(h - 1).ok().filter(|&v| v < 1 << 24)?;
    Some((above << 8) | (id & 0xff))
}

/// The id of the region `id` was split from; `None` for a base region.
pub fn parent_id(id: u32) -> Option<u32> {
    let h = heap_index(id);
    (h > 1).then(|| (((h / 2 - 1) as u32) << 8) | (id & 0xff))
}

/// Whether region `a` is region `b` or lies within it (a part split from it).
pub fn is_within(a: u32, b: u32) -> bool {
    if a & 0xff != b & 0xff {
        return false;
    }
    let (mut ha, hb) = (heap_index(a), heap_index(b));
    while ha > hb {
        ha /= 2;
    }
    ha == hb
}

/// Whether two regions share points: one lies within the other.
pub fn overlaps(a: u32, b: u32) -> bool {
    is_within(a, b) || is_within(b, a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_name_their_place_under_the_base_region() {
        let (a, b) = (child_id(3, 0).unwrap(), child_id(3, 1).unwrap());
        assert_eq!((parent_id(a), parent_id(b), parent_id(3)), (Some(3), Some(3), None));
        let deep = child_id(b, 0).unwrap();
        assert!(is_within(deep, b) && is_within(deep, 3) && !is_within(deep, a) && !is_within(3, deep));
        assert!(overlaps(3, deep) && !overlaps(a, b) && !overlaps(child_id(4, 0).unwrap(), a));
        // Down to the deepest level the 24 bits allow, and no further.
        let mut id = 7;
        for _ in 0..23 {
            id = child_id(id, 1).unwrap();
        }
        assert_eq!(child_id(id, 0), None);
        assert!(is_within(id, 7));
    }
}
