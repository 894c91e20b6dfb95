//! The saved map on disk (R-Map): written atomically after a completed run, read at the next.
//!
//! A crash in the middle of a save must never lose the map already there, so a save replaces
//! the file whole ([`crate::files::write_atomic`]). A file that does not parse or is for another grid
//! is reported and moved aside, and the run starts from an empty map.

use crate::files::{write_atomic, Access};
use crate::supervisor::Loaded;
use shared::{mapfile, TileMap};
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

/// Where the map of a `width`×`height` grid lives.
#[derive(Clone, Debug)]
pub struct MapStore {
    dir: PathBuf,
    width: u16,
    height: u16,
}

/// What [`MapStore::read`] found.
#[derive(Debug)]
pub(crate) enum SavedFile {
    /// No map saved yet.
    Missing,
    /// The map, and the file's text as it is.
    Map { map: TileMap, text: String },
    /// A file that is not a map of this grid, and why (without its path, which a GET does not
    /// tell).
    Unusable(String),
    /// A file that could not be read (permissions, I/O).
    Unreadable(String),
}

#[derive(Debug, thiserror::Error)]
pub enum MapStoreError {
    #[error("cannot write the map to {path}: {source}")]
    Write { path: PathBuf, source: io::Error },
}

impl MapStore {
    pub fn new(dir: impl Into<PathBuf>, width: u16, height: u16) -> Self {
        MapStore {
            dir: dir.into(),
            width,
            height,
        }
    }

    /// The saved map's path: one file per grid size, so changing the grid never loads a map
    /// for another one.
    pub(crate) fn path(&self) -> PathBuf {
        self.dir
            .join(format!("map-{}x{}.map", self.width, self.height))
    }

    /// Reads the saved map by the one set of rules there is: text, a map file, of this grid.
    /// Changes nothing, so a GET may use it.
    pub(crate) fn read(&self) -> SavedFile {
        let path = self.path();
        let bytes = match fs::read(&path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return SavedFile::Missing,
            Err(e) => return SavedFile::Unreadable(format!("cannot read {}: {e}", path.display())),
        };
        let text = match String::from_utf8(bytes) {
            Ok(text) => text,
            Err(e) => return SavedFile::Unusable(format!("not text: {e}")),
        };
        match mapfile::parse(&text) {
            Ok(map) if map.width() == self.width && map.height() == self.height => {
                SavedFile::Map { map, text }
            }
            Ok(map) => SavedFile::Unusable(format!(
                "the map is {}×{}, the grid is {}×{}",
                map.width(),
                map.height(),
                self.width,
                self.height
            )),
            Err(e) => SavedFile::Unusable(e.to_string()),
        }
    }

    /// Reads the saved map for a run. Never fails: a missing file is [`Loaded::None`], an
    /// unusable one is moved aside and reported.
    pub(crate) fn load(&self) -> Loaded {
        match self.read() {
            SavedFile::Missing => Loaded::None,
            SavedFile::Map { map, .. } => Loaded::Map(map),
            SavedFile::Unreadable(problem) => Loaded::Corrupt {
                problem,
                moved_to: None,
            },
            SavedFile::Unusable(problem) => {
                let path = self.path();
                Loaded::Corrupt {
                    problem: format!("{}: {problem}", path.display()),
                    moved_to: self.move_aside(&path),
                }
            }
        }
    }

    /// Renames an unusable file to `NAME.corrupt-N`, the first N free, so nothing is lost.
    fn move_aside(&self, path: &Path) -> Option<PathBuf> {
        for n in 1..1000 {
            let aside = path.with_extension(format!("map.corrupt-{n}"));
            if !aside.exists() {
                return fs::rename(path, &aside).ok().map(|_| aside);
            }
        }
        None
    }

    /// Writes `map` atomically.
    pub fn save(&self, map: &TileMap) -> Result<PathBuf, MapStoreError> {
        let path = self.path();
        let err = |source| MapStoreError::Write {
            path: path.clone(),
            source,
        };
        write_atomic(&path, mapfile::render(map).as_bytes(), Access::Private).map_err(err)?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::{Pos, Tile};

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("ddr-maps-{name}-{}", std::process::id()));
        fs::remove_dir_all(&dir).ok();
        dir
    }

    #[test]
    fn r_map_reading_follows_the_rules_of_loading_and_changes_nothing() {
        let dir = temp_dir("read");
        let store = MapStore::new(&dir, 4, 3);
        assert!(matches!(store.read(), SavedFile::Missing));
        fs::create_dir_all(&dir).unwrap();
        let other_grid = mapfile::render(&TileMap::new(5, 3).unwrap());
        fs::write(store.path(), &other_grid).unwrap();
        assert!(
            matches!(store.read(), SavedFile::Unusable(why) if why.contains("5×3")),
            "a map of another grid is unusable to both readers"
        );
        assert!(store.path().exists(), "reading moved nothing");
        assert!(matches!(
            store.load(),
            Loaded::Corrupt {
                moved_to: Some(_),
                ..
            }
        ));
        assert!(!store.path().exists(), "loading for a run moved it aside");
        let map = TileMap::new(4, 3).unwrap();
        store.save(&map).unwrap();
        assert!(
            matches!(store.read(), SavedFile::Map { map: read, text } if read == map && text == mapfile::render(&map))
        );
    }

    #[test]
    fn r_map_saves_atomically_and_loads_back() {
        let dir = temp_dir("roundtrip");
        let store = MapStore::new(&dir, 4, 3);
        assert!(matches!(store.load(), Loaded::None));
        let mut map = TileMap::new(4, 3).unwrap();
        map.set(Pos::new(2, 1), Tile::Obstacle);
        let path = store.save(&map).unwrap();
        assert_eq!(path, dir.join("map-4x3.map"));
        match store.load() {
            Loaded::Map(loaded) => assert_eq!(loaded, map),
            other => panic!("{other:?}"),
        }
        // No temporary file is left behind.
        let names: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn r_map_a_corrupt_or_mismatched_file_is_moved_aside() {
        let dir = temp_dir("corrupt");
        let store = MapStore::new(&dir, 4, 3);
        fs::create_dir_all(&dir).unwrap();
        fs::write(store.path(), "ddr-map v1 4x3\n0000\n00q0\n0000\n").unwrap();
        match store.load() {
            Loaded::Corrupt { problem, moved_to } => {
                assert!(problem.contains("line 3, column 3"), "{problem}");
                let moved = moved_to.unwrap();
                assert!(moved.exists());
                assert!(moved.to_string_lossy().ends_with(".corrupt-1"));
            }
            other => panic!("{other:?}"),
        }
        assert!(!store.path().exists());
        assert!(matches!(store.load(), Loaded::None));
        // A map for another grid size counts as unusable too.
        fs::write(store.path(), "ddr-map v1 2x2\n00\n00\n").unwrap();
        match store.load() {
            Loaded::Corrupt { problem, moved_to } => {
                assert!(problem.contains("2×2"), "{problem}");
                assert!(moved_to.unwrap().to_string_lossy().ends_with(".corrupt-2"));
            }
            other => panic!("{other:?}"),
        }
        fs::write(store.path(), [0xff, 0xfe, 0x00]).unwrap();
        assert!(matches!(store.load(), Loaded::Corrupt { .. }));
        fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn r_map_a_failed_save_keeps_the_old_map() {
        let dir = temp_dir("failed");
        let store = MapStore::new(&dir, 2, 2);
        let map = TileMap::new(2, 2).unwrap();
        store.save(&map).unwrap();
        // A save that cannot write leaves the map as it was.
        let readonly = MapStore::new(store.path(), 2, 2);
        let mut other = map.clone();
        other.set(Pos::new(1, 0), Tile::Obstacle);
        assert!(readonly.save(&other).is_err(), "the folder is a file");
        match store.load() {
            Loaded::Map(loaded) => assert_eq!(loaded, map),
            l => panic!("{l:?}"),
        }
        fs::remove_dir_all(&dir).ok();
    }
}
