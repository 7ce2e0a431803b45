//! A text picture of a scenario for the terminal: lanes as dots, each CAV's route as its number,
//! spawn points as letters, static obstacles as `#`.

use colmin_sim::{Scenario, Vec2};

/// Draws the scenario into `width` x `height` characters (the area around the CAVs' routes).
pub fn draw(s: &Scenario, width: usize, height: usize) -> String {
    let mut min = Vec2::new(f64::INFINITY, f64::INFINITY);
    let mut max = Vec2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    for r in &s.routes {
        for p in r.path.points() {
            min = Vec2::new(min.x.min(p.x), min.y.min(p.y));
            max = Vec2::new(max.x.max(p.x), max.y.max(p.y));
        }
    }
    let pad = 12.0;
    min = min - Vec2::new(pad, pad);
    max = max + Vec2::new(pad, pad);
    let mut grid = vec![vec![' '; width]; height];
    let cell = |p: Vec2| -> Option<(usize, usize)> {
        let fx = (p.x - min.x) / (max.x - min.x);
        let fy = (max.y - p.y) / (max.y - min.y);
        if !(0.0..1.0).contains(&fx) || !(0.0..1.0).contains(&fy) {
            return None;
        }
        Some(((fy * height as f64) as usize, (fx * width as f64) as usize))
    };
    let step = ((max.x - min.x) / width as f64).min((max.y - min.y) / height as f64).max(0.2) / 2.0;
    let trace = |grid: &mut Vec<Vec<char>>, line: &colmin_sim::Polyline, ch: char, over: bool| {
        let n = (line.length() / step).ceil() as usize;
        for k in 0..=n {
            if let Some((r, c)) = cell(line.point_at(line.length() * k as f64 / n.max(1) as f64)) {
                let cur = grid[r][c];
                grid[r][c] = if over && cur.is_ascii_digit() && cur != ch {
                    '*'
                } else if over || cur == ' ' {
                    ch
                } else {
                    cur
                };
            }
        }
    };
    for l in s.map.lanes() {
        trace(&mut grid, &l.center, '.', false);
    }
    for (i, r) in s.routes.iter().enumerate() {
        let ch = char::from_digit(((i + 1) % 10) as u32, 10).unwrap_or('?');
        trace(&mut grid, &r.path, ch, true);
    }
    for (i, r) in s.routes.iter().enumerate() {
        if let Some((row, c)) = cell(r.path.start()) {
            grid[row][c] = (b'A' + (i as u8 % 26)) as char;
        }
    }
    for st in &s.file.statics {
        if let Some(l) = s.map.lane_by_name(&st.lane) {
            if let Some((row, c)) = cell(l.center.point_at(st.offset)) {
                grid[row][c] = '#';
            }
        }
    }
    let mut out = String::new();
    for row in grid {
        let line: String = row.into_iter().collect();
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out.push_str(&format!(
        "legend: . lane centre, 1-9 route of cav1-cav9, * routes overlap, A-H spawn of cav1-cav8, # obstacle; x {:.0}..{:.0} m, y {:.0}..{:.0} m\n",
        min.x, max.x, min.y, max.y
    ));
    out
}
