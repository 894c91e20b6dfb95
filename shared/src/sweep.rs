//! The arithmetic of a back-and-forth sweep of an empty room: the yardstick for coverage, the
//! lanes the cleaner prefers, and the bound that tells a run that never ends from a long one.

/// A generous bound on the actions of any run in a `width`×`height` room, for tests and the
/// simulator to tell a run that never ends from a long one.
pub fn action_limit(width: u16, height: u16) -> usize {
    let tiles = usize::from(width) * usize::from(height);
    64 * tiles + 1024
}

/// The actions of a back-and-forth sweep of an empty room, from the start facing north to the
/// end-point, in whichever lanes are the cheaper there: the yardstick for coverage.
pub fn sweep_actions(width: u16, height: u16) -> usize {
    row_sweep(width, height).min(column_sweep(width, height))
}

/// Whether sweeping an empty `width`×`height` room in north–south lanes takes fewer actions
/// than in east–west ones: tall rooms, where fewer, longer lanes turn less.
pub fn columns_are_cheaper(width: u16, height: u16) -> bool {
    column_sweep(width, height) < row_sweep(width, height)
}

/// A sweep in east–west lanes from the top.
fn row_sweep(width: u16, height: u16) -> usize {
    let (w, h) = (usize::from(width), usize::from(height));
    if w == 1 {
        // One column: turn round, drive down.
        return if h == 1 { 0 } else { 2 + (h - 1) };
    }
    // Turn east, first lane; then per lane: turn, down, turn, across.
    let lanes = 1 + (w - 1) + (h - 1) * (3 + (w - 1));
    // An even number of lanes ends on the left: turn round and drive to the end-point.
    if h % 2 == 0 {
        lanes + 2 + (w - 1)
    } else {
        lanes
    }
}

/// A sweep in north–south lanes from the left: the room turned a quarter, but starting with
/// two turns to face south instead of one to face east.
fn column_sweep(width: u16, height: u16) -> usize {
    if height == 1 {
        return row_sweep(width, height);
    }
    row_sweep(height, width) + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_yardstick() {
        assert_eq!(sweep_actions(8, 8), 87);
        assert_eq!(sweep_actions(1, 1), 0);
        assert_eq!(sweep_actions(3, 1), 3);
        // Tall rooms sweep in columns: two turns to face south, then 6 + 3 + 6 + 3 + 6.
        assert_eq!(sweep_actions(3, 7), 26);
        assert!(columns_are_cheaper(3, 7) && !columns_are_cheaper(7, 3));
        assert!(!columns_are_cheaper(8, 8) && !columns_are_cheaper(1, 9));
    }
}
