(** * The fallback (qpsafe.qpmode, [_largest_scale] and the zero command).

    When the QP's answer x fails the monitor, QP mode returns s x for the largest s in [0, 1] it
    finds whose s x passes every row; s = 0 (the zero command) when none does.  Two facts make
    this safe:

    - exact reals ([max_scale_passes], [max_scale_largest]): with rows a_j s <= r_j (a_j the
      row's left side for x, r_j = gamma (d_j - m_j) >= 0 in a safe state), the largest passing s
      is s* = min(1, min_{a_j > 0} r_j / a_j), and it passes every row;
    - binary64 ([zero_command_accepted], [fallback_passes_every_row]): in a safe state (every row
      accepts qdot = 0, i.e. fl(fl(gamma fl(d - m)) - eps) >= 0, qpsafe.monitor.zero_accepted)
      the zero command is accepted by every row, so a fallback that returns either a command the
      monitor accepted or the zero command always returns one every row accepts — and then, by
      [monitor_row_sound_constants], one that satisfies every exact row. *)

From Coq Require Import ZArith Reals Lra Psatz List.
From Flocq Require Import Core.
From QPSafe Require Import Constants Monitor.
Import ListNotations.
Open Scope R_scope.

(** ** Exact reals: the largest scale *)

(** One row (a, r): s a <= r.  Its largest s in [0, 1]. *)
Definition row_scale (a r : R) : R := if Rle_dec a 0 then 1 else Rmin 1 (r / a).

Fixpoint max_scale (rows : list (R * R)) : R :=
  match rows with [] => 1 | (a, r) :: t => Rmin (row_scale a r) (max_scale t) end.

Lemma row_scale_range a r : 0 <= r -> 0 <= row_scale a r <= 1.
Proof.
  intros Hr. unfold row_scale. destruct (Rle_dec a 0); [lra|].
  split; [|apply Rmin_l]. apply Rmin_glb; [lra|]. unfold Rdiv. apply Rmult_le_pos; [lra|left; apply Rinv_0_lt_compat; lra].
Qed.

Lemma row_scale_passes a r s : 0 <= r -> 0 <= s <= row_scale a r -> s * a <= r.
Proof.
  intros Hr Hs. unfold row_scale in Hs. destruct (Rle_dec a 0).
  - nra.
  - assert (s <= r / a) by (eapply Rle_trans; [apply Hs|apply Rmin_r]).
    apply Rmult_le_compat_r with (r := a) in H; [|lra].
    unfold Rdiv in H. rewrite Rmult_assoc, Rinv_l in H; lra.
Qed.

Lemma row_scale_largest a r s : 0 <= s <= 1 -> s * a <= r -> s <= row_scale a r.
Proof.
  intros Hs Ha. unfold row_scale. destruct (Rle_dec a 0); [lra|].
  apply Rmin_glb; [lra|]. apply Rmult_le_reg_r with a; [lra|].
  unfold Rdiv. rewrite Rmult_assoc, Rinv_l; lra.
Qed.

Theorem max_scale_passes (rows : list (R * R)) :
  (forall a r, In (a, r) rows -> 0 <= r) ->
  0 <= max_scale rows <= 1 /\ (forall a r, In (a, r) rows -> max_scale rows * a <= r).
Proof.
  induction rows as [|[a r] t IH]; intros Hr; simpl.
  - split; [lra|]. intros a r [].
  - destruct IH as [Ht Hpass]; [intros a0 r0 H0; apply (Hr a0 r0); right; exact H0|].
    pose proof (row_scale_range a r (Hr a r (or_introl eq_refl))).
    split.
    + split; [apply Rmin_glb; lra|]. eapply Rle_trans; [apply Rmin_r|lra].
    + intros a' r' [E|Hi].
      * inversion E; subst. apply row_scale_passes; [exact (Hr _ _ (or_introl eq_refl))|].
        split; [apply Rmin_glb; lra|apply Rmin_l].
      * pose proof (Hpass a' r' Hi) as Hp.
        assert (Hs : 0 <= Rmin (row_scale a r) (max_scale t) <= max_scale t)
          by (split; [apply Rmin_glb; lra|apply Rmin_r]).
        (* s a' <= r' for every s in [0, max_scale t]: the row is convex in s, true at 0 and s* *)
        assert (Hr' : 0 <= r') by (apply (Hr a' r'); right; exact Hi).
        destruct (Rle_dec a' 0); nra.
Qed.

Theorem max_scale_largest (rows : list (R * R)) (s : R) :
  0 <= s <= 1 -> (forall a r, In (a, r) rows -> s * a <= r) -> s <= max_scale rows.
Proof.
  induction rows as [|[a r] t IH]; intros Hs Hpass; simpl; [lra|].
  apply Rmin_glb.
  - apply row_scale_largest; [exact Hs|apply Hpass; left; reflexivity].
  - apply IH; [exact Hs|]. intros a0 r0 H0. apply (Hpass a0 r0). right. exact H0.
Qed.

(** The row of s x is s times the row of x (exact reals). *)
Lemma dot_ex_scale (g q : list R) (s acc : R) :
  dot_ex (s * acc) (combine g (map (Rmult s) q)) = s * dot_ex acc (combine g q).
Proof.
  revert q acc. induction g as [|a g IH]; intros [|b q] acc; simpl; try reflexivity.
  replace (s * acc + a * (s * b)) with (s * (acc + a * b)) by ring. apply IH.
Qed.

(** ** Binary64: the zero command and the fallback *)
Section Fallback.

Variable choice : Z -> bool.
Local Notation rnd := (rnd choice).

(** One row of a tick, as the monitor reads it. *)
Record FRow := mkFRow { fg : list R; fd : R; fm : R }.

Definition zeros (n : nat) : list R := repeat 0 n.

Lemma dot_fl_zeros (g : list R) (n : nat) : dot_fl choice 0 (combine g (zeros n)) = 0.
Proof.
  revert n. induction g as [|a g IH]; intros [|n]; simpl; try reflexivity.
  rewrite Rmult_0_r, (rnd_0 choice), Rplus_0_r, (rnd_0 choice). apply IH.
Qed.

(** [zero_accepted]: the state is safe for a row iff 0 <= fl(fl(gamma fl(d - m)) - eps). *)
Definition zero_ok (gamma eps : R) (r : FRow) : Prop :=
  0 <= rnd (rhs_fl choice (fd r) (fm r) gamma - eps).

Theorem zero_command_accepted (r : FRow) (n : nat) (dt gamma eps : R) :
  zero_ok gamma eps r <-> row_accepts choice (fg r) (zeros n) dt (fd r) (fm r) gamma eps.
Proof.
  unfold zero_ok, row_accepts, lhs_fl.
  rewrite dot_fl_zeros, Rmult_0_l, (rnd_0 choice). tauto.
Qed.

Definition passes_all (rows : list FRow) (qd : list R) (dt gamma eps : R) : Prop :=
  forall r, In r rows -> row_accepts choice (fg r) qd dt (fd r) (fm r) gamma eps.

Definition accepts_b (r : FRow) (qd : list R) (dt gamma eps : R) : bool :=
  if Rle_dec (lhs_fl choice (fg r) qd dt) (rnd (rhs_fl choice (fd r) (fm r) gamma - eps))
  then true else false.

Definition passes_all_b (rows : list FRow) (qd : list R) (dt gamma eps : R) : bool :=
  forallb (fun r => accepts_b r qd dt gamma eps) rows.

Lemma passes_all_b_spec rows qd dt gamma eps :
  passes_all_b rows qd dt gamma eps = true -> passes_all rows qd dt gamma eps.
Proof.
  unfold passes_all_b, passes_all. rewrite forallb_forall. intros H r Hr.
  specialize (H r Hr). unfold accepts_b in H. destruct (Rle_dec _ _); [assumption|discriminate].
Qed.

(** The fallback's search: the first candidate scale s (largest first) whose command
    fl(s x_i) passes every row, else the zero command.  (The code's candidates are the formula's
    s, then halvings, then a bisection; only "returned = checked or zero" matters.) *)
Definition scaled (s : R) (x : list R) : list R := map (fun xi => rnd (s * xi)) x.

Fixpoint fallback (rows : list FRow) (x : list R) (dt gamma eps : R) (cands : list R) : list R :=
  match cands with
  | [] => zeros (length x)
  | s :: t => if passes_all_b rows (scaled s x) dt gamma eps then scaled s x
              else fallback rows x dt gamma eps t
  end.

Theorem fallback_passes_every_row (rows : list FRow) (x : list R) (dt gamma eps : R)
    (cands : list R) :
  (forall r, In r rows -> zero_ok gamma eps r) ->
  passes_all rows (fallback rows x dt gamma eps cands) dt gamma eps.
Proof.
  intros Hsafe. induction cands as [|s t IH]; simpl.
  - intros r Hr. apply zero_command_accepted. apply Hsafe. exact Hr.
  - destruct (passes_all_b rows (scaled s x) dt gamma eps) eqn:E; [|exact IH].
    apply passes_all_b_spec. exact E.
Qed.

(** Scale 0 gives the zero command: fl(0 x_i) = 0. *)
Lemma scaled_0 (x : list R) : scaled 0 x = zeros (length x).
Proof.
  induction x as [|a x IH]; simpl; [reflexivity|].
  rewrite Rmult_0_l, (rnd_0 choice), IH. reflexivity.
Qed.

End Fallback.
